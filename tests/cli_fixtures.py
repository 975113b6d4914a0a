"""Tiny input files for the command-line table (tests/test_cli_table.py): one of every kind a
command reads, each small enough that a command on it runs in about a second."""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

REPO = Path(__file__).resolve().parent.parent
CONFIG_ET17 = REPO / "config" / "et17.toml"
GOLDEN_LOG = REPO / "tests" / "data" / "golden_input.log"
MOTOR_FILE = REPO / "config" / "motors" / "emrax188hv.toml"


def write_columns(path: Path, columns: Mapping[str, Sequence[float] | np.ndarray]) -> Path:
    """A CSV with one column per entry (name -> values), 6 significant digits."""
    names = list(columns)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*(columns[n] for n in names), strict=True):
            w.writerow([f"{float(x):.6g}" for x in row])
    return path


class CellColumns(Protocol):
    """The four equally long columns a record writer reads (s, A discharge positive, V, °C)."""

    @property
    def time_s(self) -> npt.ArrayLike: ...
    @property
    def current_a(self) -> npt.ArrayLike: ...
    @property
    def voltage_v(self) -> npt.ArrayLike: ...
    @property
    def temperature_c(self) -> npt.ArrayLike: ...


def _cell_record(path: Path, data: CellColumns) -> Path:
    return write_columns(path, {name: getattr(data, name) for name in
                                ("time_s", "current_a", "voltage_v", "temperature_c")})


def write_cell_mat(path: Path, data: CellColumns) -> Path:
    """A cell record (``time_s``, ``current_a`` discharge positive, ``voltage_v``,
    ``temperature_c``) as the Panasonic tester writes it: MATLAB struct ``meas``, discharge
    NEGATIVE."""
    import scipy.io

    t = np.asarray(data.time_s, dtype=np.float64)
    i = np.asarray(data.current_a, dtype=np.float64)
    col = lambda x: np.asarray(x, dtype=np.float64).reshape(-1, 1)  # noqa: E731
    ah = np.concatenate(([0.0], np.cumsum(i[1:] * np.diff(t)))) / 3600.0
    scipy.io.savemat(str(path), {"meas": {
        "Time": col(t), "Voltage": col(data.voltage_v), "Current": col(-i),
        "Ah": col(-ah), "Battery_Temp_degC": col(data.temperature_c),
        "Chamber_Temp_degC": col(np.full(t.size, 25.0))}})
    return path


def build_cell(folder: Path) -> dict[str, str]:
    """A cell parameter file, two records of it and its OCV table (name -> path)."""
    from controller.battery.params import save_cell_parameters
    from sim_harness.diagnose.synthetic import CAPACITY_AH, battery_pair, ocv_table, true_cell

    folder.mkdir(parents=True, exist_ok=True)
    pair = battery_pair(seed=3, hidden=(), duration_s=400.0)
    fx = {"capacity": f"{CAPACITY_AH:g}",
          "cell_cal": str(_cell_record(folder / "cell_cal.csv", pair.cal)),
          "cell_val": str(_cell_record(folder / "cell_val.csv", pair.val)),
          "cell_mat": str(write_cell_mat(folder / "cell_cal.mat", pair.cal))}
    soc, ocv = ocv_table()
    fx["ocv"] = str(write_columns(folder / "ocv.csv", {"soc": soc, "ocv_v": ocv}))
    cell, _ = true_cell({})
    save_cell_parameters(cell, folder / "cell.json")
    fx["cell"] = str(folder / "cell.json")
    return fx


def build(folder: Path) -> dict[str, str]:
    """Write every fixture into ``folder``; return name -> path (the table's placeholders)."""
    from controller.cli import main
    from controller.thermal.params import load_motor_thermal_parameters
    from controller.vehicle.params import save_vehicle_parameters
    from sim_harness.diagnose.synthetic import thermal_pair, vehicle_trip
    from sim_harness.thermal.reference import write_reference_csv
    from sim_harness.vehicle.synthetic import TRUE, synthetic_trip
    from sim_harness.vehicle.trip import write_generic_trip

    fx: dict[str, str] = {"et17": str(CONFIG_ET17), "golden": str(GOLDEN_LOG),
                          "motor": str(MOTOR_FILE), **build_cell(folder)}
    write_reference_csv(str(folder / "motor_a.csv"), load_motor_thermal_parameters(MOTOR_FILE),
                        duration_s=300.0, dt_s=1.0, seed=1)
    write_reference_csv(str(folder / "motor_b.csv"), load_motor_thermal_parameters(MOTOR_FILE),
                        duration_s=300.0, dt_s=1.0, seed=2)
    fx["motor_a"], fx["motor_b"] = str(folder / "motor_a.csv"), str(folder / "motor_b.csv")
    _, tcal, tval = thermal_pair(4, (), str(CONFIG_ET17), duration_s=300.0)
    for name, d in (("heat_cal", tcal), ("heat_val", tval)):
        fx[name] = str(write_columns(folder / f"{name}.csv", {
            n: getattr(d, n) for n in ("time_s", "i_rms_a", "speed_rpm", "coolant_c",
                                       "winding_c")}))
    write_generic_trip(synthetic_trip(TRUE, repeats=1), folder / "trip.csv")
    fx["trip"] = str(folder / "trip.csv")
    save_vehicle_parameters(TRUE, folder / "vehicle.json")
    fx["vehicle"] = str(folder / "vehicle.json")
    rng = np.random.default_rng(5)
    for name in ("drive_cal", "drive_val"):
        write_generic_trip(vehicle_trip(rng, (), 300.0, name), folder / f"{name}.csv")
        fx[name] = str(folder / f"{name}.csv")
    sim_dir = folder / "sim"
    code = main(["sim", "endurance", "--out", str(sim_dir), "--laps", "2", "--no-plots",
                 "--quiet"])
    assert code == 0, "the simulator fixture did not run"
    fx["simdir"] = str(sim_dir)
    return fx
