"""Battery models: n-RC equivalent circuit (tables over SoC × temperature), pack scaling, SoC EKF.

Cell level unless a name says pack; discharge current
positive; SoC a fraction 0..1; °C; s. Nothing here imports scipy (filterpy_reference and bench
import filterpy lazily and are not used by the runtime).
"""

from controller.battery.ecm import (
    EcmCell,
    SimulationResult,
    predict_terminal_voltage,
    simulate,
    soc_from_ocv,
)
from controller.battery.ekf import EkfSettings, SocEkf
from controller.battery.extensions import CellExtensions, ExtensionState
from controller.battery.pack import PackConfiguration, PackModel, pack_parameters
from controller.battery.params import (
    FORMAT_VERSION,
    CellParameters,
    ParameterError,
    load_cell_parameters,
    save_cell_parameters,
)
from controller.battery.tables import Table1D, Table2D

__all__ = [
    "FORMAT_VERSION",
    "CellExtensions",
    "CellParameters",
    "EcmCell",
    "EkfSettings",
    "ExtensionState",
    "PackConfiguration",
    "PackModel",
    "ParameterError",
    "SimulationResult",
    "SocEkf",
    "Table1D",
    "Table2D",
    "load_cell_parameters",
    "pack_parameters",
    "predict_terminal_voltage",
    "save_cell_parameters",
    "simulate",
    "soc_from_ocv",
]
