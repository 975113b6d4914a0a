"""The "truth" 144s3p pack: the controller's cell model with other parameters and cell spread.

Choice (kept fast): ONE mean cell (:class:`controller.battery.ecm.EcmCell`, the same model code as
the controller) runs every tick with the truth parameters — the controller's table with systematic
offsets (capacity, R0 and RC scale factors, an OCV offset). The Ns series groups (each Np cells in
parallel) differ from the mean cell by a capacity factor c_g, a resistance factor r_g, an initial
SoC offset d_g and a cooling factor h_g (normal draws from the seed, normalised to mean 1 / 0):

    soc_g = soc0 + d_g − (soc0 − soc_mean) / c_g     (series string: same charge through all)
    V_g   = OCV(soc_g, T_g) − r_g (R0 i + Σ v_rc)   (RC state scales with r_g, τ common)
    T_g   = T_amb + h_g (T_mean − T_amb)

so the pack voltage is Ns·V_mean + ΔOCV, ΔOCV = Σ_g OCV(soc_g) − Ns·OCV(soc_mean) (exact for
Σ r_g = Ns). The numpy vector over the groups (cell voltages, temperatures, ΔOCV) is evaluated at
the BMS cell-report rate only; the per-tick path is plain floats. The mean-cell temperature is
lumped: C dT/dt = i (R0 i + Σ v_rc) − G (T − T_amb) per cell (irreversible heat only).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import NDArray

from controller.battery.ecm import EcmCell
from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D
from sim_harness.sim.config import BatterySim

FloatArray = NDArray[np.float64]


def _scaled(table: Table2D, factor: float, offset: float = 0.0) -> Table2D:
    return Table2D(table.soc_grid, table.temp_grid_c, np.asarray(table.values) * factor + offset)


def truth_cell_parameters(cell: CellParameters, cfg: BatterySim) -> CellParameters:
    """The controller's cell table with the configured systematic offsets."""
    prov = dict(cell.provenance)
    prov["sim_truth_offsets"] = {
        "capacity_scale": cfg.capacity_scale, "r0_scale": cfg.r0_scale,
        "rc_scale": cfg.rc_scale, "ocv_offset_v": cfg.ocv_offset_v,
    }
    return dataclasses.replace(
        cell,
        name=f"{cell.name} (sim truth)",
        capacity_ah=Table1D(cell.capacity_ah.temp_grid_c,
                            np.asarray(cell.capacity_ah.values) * cfg.capacity_scale),
        ocv_v=_scaled(cell.ocv_v, 1.0, cfg.ocv_offset_v),
        r0_ohm=_scaled(cell.r0_ohm, cfg.r0_scale),
        r_rc_ohm=tuple(_scaled(t, cfg.rc_scale) for t in cell.r_rc_ohm),
        provenance=prov,
    )


def _normalised(rng: np.random.Generator, n: int, sigma: float, mean: float,
                lo: float) -> FloatArray:
    x = rng.standard_normal(n) * sigma
    x = x - x.mean() + mean
    return np.maximum(x, lo)


class SocSlice:
    """A :class:`Table2D` with one temperature node, evaluated at many SoC values (clamped to
    [0, 1] and to the grid): the arithmetic of ``Table2D.evaluate`` — segment i, weight
    w = (x − s_i)/(s_(i+1) − s_i), value v_i + w (v_(i+1) − v_i) — with the per-segment arrays
    precomputed, so the values are the same to the bit (a test checks)."""

    def __init__(self, table: Table2D) -> None:
        grid = np.asarray(table.soc_grid)
        if table.temp_grid_c.size != 1 or grid.size < 2:
            raise ValueError("SocSlice needs a table with one temperature and >= 2 SoC nodes")
        col = np.asarray(table.values)[:, 0]
        self._lo = max(0.0, float(grid[0]))
        self._hi = min(1.0, float(grid[-1]))
        if self._lo > self._hi:
            raise ValueError("SocSlice: the SoC grid lies outside [0, 1]")
        self._inner = grid[1:-1].copy()  # searchsorted here = the clamped segment index
        # per segment: start node, length, start value, value step (one row per segment)
        self._seg = np.stack([grid[:-1], grid[1:] - grid[:-1], col[:-1], col[1:] - col[:-1]],
                             axis=1)

    def __call__(self, soc: FloatArray) -> FloatArray:
        """Values at ``soc`` (fractions; an array)."""
        x = np.minimum(np.maximum(soc, self._lo), self._hi)  # np.clip, without its wrapper
        s0, ds, v0, dv = self._seg[np.searchsorted(self._inner, x, side="right")].T
        out: FloatArray = v0 + (x - s0) / ds * dv
        return out


class TruthPack:
    """Mean cell + per-series-group spread (see the module docstring). Discharge current +."""

    def __init__(self, cell: CellParameters, cfg: BatterySim, n_series: int, n_parallel: int,
                 ambient_temp_c: float, rng: np.random.Generator) -> None:
        self.params = truth_cell_parameters(cell, cfg)
        self.cfg = cfg
        self.ns = n_series
        self.np_ = float(n_parallel)
        self.ambient_c = ambient_temp_c
        self.cell = EcmCell(self.params, cfg.initial_soc_fraction)
        self.soc0 = cfg.initial_soc_fraction
        self.capacity_factor = _normalised(rng, n_series, cfg.capacity_spread_sigma, 1.0, 0.5)
        r = _normalised(rng, n_series, cfg.resistance_spread_sigma, 1.0, 0.3)
        self.resistance_factor = r * (n_series / r.sum())
        self.soc_offset = _normalised(rng, n_series, cfg.soc_spread_sigma, 0.0, -1.0)
        self.cooling_factor = _normalised(rng, n_series, cfg.cooling_spread_sigma, 1.0, 0.3)
        self.temp_c = cfg.initial_temp_c
        self._c_inv = 1.0 / cfg.cell_heat_capacity_j_per_k
        self._g = cfg.cell_cooling_w_per_k
        self.delta_ocv_v = 0.0
        self.voltage_v = 0.0
        self.cell_v_min = self.cell_v_max = 0.0
        self.cell_t_min = self.cell_t_max = self.temp_c
        self.group_soc_min = self.soc0
        self.heat_w = 0.0
        self._r0_cache = 0.0
        self._r0_soc = self._r0_temp = math.nan
        self._r0_table = self.params.r0_ohm
        self._ocv_table = self.params.ocv_v
        self._soc_base = self.soc0 + self.soc_offset
        # min and max of T_g = T_amb + h_g (T − T_amb) sit at the extreme h_g (float rounding is
        # monotone), so the BMS-rate refresh needs no temperature vector on a 1-D OCV table
        self._h_min = float(self.cooling_factor.min())
        self._h_max = float(self.cooling_factor.max())
        try:
            self._ocv_slice: SocSlice | None = SocSlice(self.params.ocv_v)
        except ValueError:
            self._ocv_slice = None  # OCV depends on temperature: the general evaluate
        self.refresh_groups(0.0)
        self.voltage_v = self.terminal_voltage_v(0.0)

    # --- per tick (plain floats) ------------------------------------------------------------
    @property
    def soc(self) -> float:
        """Mean-cell SoC fraction (what a coulomb counter on the pack says)."""
        return self.cell.soc

    def emf_and_resistance(self) -> tuple[float, float]:
        """(E [V], R [Ω]) of the pack seen by the DC link now: V = E − R·I."""
        c = self.cell
        t = self.temp_c
        soc = c.soc
        r0 = self._r0_cache = self._r0_table.value_slope(soc, t)[0]  # params.r0_ohm(soc, t)
        self._r0_soc, self._r0_temp = soc, t
        e = self.ns * (self._ocv_table.value_slope(soc, t)[0] - sum(c.v_rc_v)) + \
            self.delta_ocv_v  # c.ocv(t)
        return e, self.ns * r0 / self.np_

    def step(self, pack_current_a: float, dt_s: float) -> None:
        """Hold ``pack_current_a`` over ``dt_s``: cell state, lumped temperature, terminal V."""
        c = self.cell
        i = pack_current_a / self.np_
        t = self.temp_c
        soc = c.soc
        r0 = self._r0_cache if self._r0_soc == soc and self._r0_temp == t else \
            self._r0_table.value_slope(soc, t)[0]
        self.heat_w = i * (r0 * i + sum(c.v_rc_v))
        c.step(i, t, dt_s)
        self.temp_c = t + dt_s * self._c_inv * (self.heat_w - self._g * (t - self.ambient_c))
        self.voltage_v = self.terminal_voltage_v(pack_current_a)

    def terminal_voltage_v(self, pack_current_a: float) -> float:
        """Pack terminal voltage [V] at the present state."""
        return self.ns * self.cell.terminal_voltage(pack_current_a / self.np_, self.temp_c) + \
            self.delta_ocv_v

    # --- BMS rate (numpy over the series groups) ---------------------------------------------
    def refresh_groups(self, pack_current_a: float) -> None:
        """Group SoC, temperatures and voltages; updates ΔOCV and the min/max the BMS reports."""
        c = self.cell
        amb = self.ambient_c
        d_t = self.temp_c - amb
        soc_g = self._soc_base - (self.soc0 - c.soc) / self.capacity_factor
        if self._ocv_slice is not None:
            ocv_g = self._ocv_slice(soc_g)
        else:
            t_g = amb + self.cooling_factor * d_t
            ocv_g = self.params.ocv_v.evaluate(np.clip(soc_g, 0.0, 1.0), t_g)
        ocv_mean = c.ocv(self.temp_c)
        self.delta_ocv_v = float(ocv_g.sum()) - self.ns * ocv_mean
        i = pack_current_a / self.np_
        drop = self.params.r0_ohm(c.soc, self.temp_c) * i + sum(c.v_rc_v)
        v_g = ocv_g - self.resistance_factor * drop
        self.cell_v_min = float(v_g.min())
        self.cell_v_max = float(v_g.max())
        t_lo = amb + self._h_min * d_t
        t_hi = amb + self._h_max * d_t
        self.cell_t_min, self.cell_t_max = (t_lo, t_hi) if d_t >= 0.0 else (t_hi, t_lo)
        self.group_soc_min = float(soc_g.min())

    def pack_current_for_power_a(self, power_w: float) -> float:
        """Pack current [A] giving ``power_w`` at the DC link (capped at the max-power point)."""
        e, r = self.emf_and_resistance()
        disc = e * e - 4.0 * r * power_w
        if disc <= 0.0:
            return e / (2.0 * r)
        return (e - math.sqrt(disc)) / (2.0 * r)
