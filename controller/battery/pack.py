"""Cell → pack scaling for identical cells (Quilici et al. 2026, eq. 6–8).

Ns cells in series, Np in parallel: pack V = Ns × cell V, pack I = Np × cell I; equivalently
R_pack = R·Ns/Np, C_pack = C·Np/Ns (so τ is unchanged), OCV_pack = Ns·OCV, Q_pack = Np·Q.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.battery.ecm import EcmCell
from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D


@dataclass(frozen=True)
class PackConfiguration:
    """Series/parallel arrangement of identical cells (e.g. ET-17: 144s3p)."""

    n_series: int
    n_parallel: int

    def __post_init__(self) -> None:
        for key in ("n_series", "n_parallel"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{key} must be an integer >= 1, got {value!r}")

    @property
    def n_cells(self) -> int:
        """Total number of cells."""
        return self.n_series * self.n_parallel

    def cell_current_a(self, pack_current_a: float) -> float:
        """Current through one cell [A]."""
        return pack_current_a / self.n_parallel

    def pack_current_a(self, cell_current_a: float) -> float:
        """Pack current [A] for a given cell current."""
        return cell_current_a * self.n_parallel

    def pack_voltage_v(self, cell_voltage_v: float) -> float:
        """Pack voltage [V] for a given cell voltage."""
        return cell_voltage_v * self.n_series

    def cell_voltage_v(self, pack_voltage_v: float) -> float:
        """Mean cell voltage [V] for a given pack voltage."""
        return pack_voltage_v / self.n_series

    def pack_capacity_ah(self, cell_capacity_ah: float) -> float:
        """Pack capacity [Ah]."""
        return cell_capacity_ah * self.n_parallel

    def pack_resistance_ohm(self, cell_resistance_ohm: float) -> float:
        """Eq. 6: R_pack = R · Ns / Np."""
        return cell_resistance_ohm * self.n_series / self.n_parallel

    def pack_capacitance_f(self, cell_capacitance_f: float) -> float:
        """Eq. 7: C_pack = C · Np / Ns."""
        return cell_capacitance_f * self.n_parallel / self.n_series


def _scaled(table: Table2D, factor: float) -> Table2D:
    return Table2D(table.soc_grid, table.temp_grid_c, np.asarray(table.values) * factor)


def pack_parameters(params: CellParameters, config: PackConfiguration) -> CellParameters:
    """The pack as one equivalent 'cell' by eq. 6–8 (usable with EcmCell/simulate/SocEkf).

    Resistances × Ns/Np, τ unchanged (R·C invariant), OCV and voltage limits × Ns, capacity and
    current ratings × Np. Provenance records the scaling.
    """
    ns, npar = config.n_series, config.n_parallel
    r_factor = ns / npar
    prov = dict(params.provenance)
    prov["pack_scaling"] = {
        "n_series": ns,
        "n_parallel": npar,
        "formula": "R*Ns/Np, C*Np/Ns (tau unchanged), OCV*Ns, Q*Np (Quilici et al. 2026, eq. 6-8)",
        "cell_parameters": params.name,
    }
    return dataclasses.replace(
        params,
        name=f"{params.name} {ns}s{npar}p",
        capacity_ah=Table1D(params.capacity_ah.temp_grid_c, params.capacity_ah.values * npar),
        ocv_v=_scaled(params.ocv_v, ns),
        r0_ohm=_scaled(params.r0_ohm, r_factor),
        r_rc_ohm=tuple(_scaled(t, r_factor) for t in params.r_rc_ohm),
        tau_rc_s=params.tau_rc_s,
        voltage_min_v=params.voltage_min_v * ns,
        voltage_max_v=params.voltage_max_v * ns,
        max_discharge_current_a=params.max_discharge_current_a * npar,
        max_charge_current_a=params.max_charge_current_a * npar,
        nominal_voltage_v=(
            None if params.nominal_voltage_v is None else params.nominal_voltage_v * ns
        ),
        provenance=prov,
    )


class PackModel:
    """Pack of identical cells: one EcmCell driven with I/Np, voltage × Ns.

    ``soc`` is the (common) cell SoC; ``cell.v_rc_v`` are cell-level RC voltages.
    """

    __slots__ = ("_np", "_ns", "cell", "config")

    def __init__(
        self,
        params: CellParameters,
        config: PackConfiguration,
        soc: float,
        v_rc_v: Sequence[float] | None = None,
    ) -> None:
        self.config = config
        self.cell = EcmCell(params, soc, v_rc_v)
        self._ns = float(config.n_series)
        self._np = float(config.n_parallel)

    @property
    def soc(self) -> float:
        """SoC fraction (all cells equal)."""
        return self.cell.soc

    @property
    def extrapolating(self) -> bool:
        """True when the last step/voltage clamped a table lookup."""
        return self.cell.extrapolating

    def step(self, pack_current_a: float, temp_c: float, dt_s: float) -> None:
        """Advance by ``dt_s`` with the pack current (discharge positive)."""
        self.cell.step(pack_current_a / self._np, temp_c, dt_s)

    def terminal_voltage(self, pack_current_a: float, temp_c: float) -> float:
        """Pack terminal voltage [V]."""
        return self._ns * self.cell.terminal_voltage(pack_current_a / self._np, temp_c)

    def ocv_v(self, temp_c: float) -> float:
        """Pack open-circuit voltage [V]."""
        return self._ns * self.cell.ocv(temp_c)
