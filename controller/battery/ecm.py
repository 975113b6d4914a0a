"""n-RC equivalent-circuit cell model: exact zero-order-hold discretisation + coulomb counting.

Equations (cell level, discharge current ``i`` positive, SoC fraction, τ_j and R_j from tables)::

    v_j[k]  = e^(−Δt/τ_j) v_j[k−1] + R_j (1 − e^(−Δt/τ_j)) i[k]      (exact ZOH, i held over Δt)
    soc[k]  = soc[k−1] − i[k] Δt / (3600 Q(T[k]))
    V[k]    = OCV(soc[k], T[k]) − R0(soc[k], T[k]) i[k] − Σ_j v_j[k]

with Δt = t[k] − t[k−1]; the current sample ``i[k]`` is taken to hold over the interval that ends
at t[k] (so one tick is ``step(i, T, Δt)`` then ``terminal_voltage(i, T)``). R_j, τ_j and Q are
evaluated at the state before the step (soc[k−1]) and T[k]. ``EcmCell`` (plain floats, runtime)
and ``simulate`` (numpy, fitting) implement the same equations; a test checks they agree.
With ``params.extensions`` set (hysteresis, charge-direction R0 and its SoC ramp, Butler–Volmer
charge transfer, current sensor gain/offset, current lag, surface concentration; see
``extensions.py``) both apply them the same way: the given current is the measured one, corrected
(and lagged) first; the OCV is felt at the surface SoC z − Δz; ΔV is added to V.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.battery.extensions import (
    ExtensionState,
    cell_current_vectorised,
    ct_branch_current_vectorised,
    extra_voltage_vectorised,
    hysteresis_vectorised,
    surface_drop_vectorised,
)
from controller.battery.params import CellParameters
from controller.battery.tables import GridWeights, Table2D, stack_if_shared

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_SECONDS_PER_HOUR = 3600.0
# Largest decay exponent summed inside one block of the vectorised RC recursion (e^600 < 1e261).
_BLOCK_EXPONENT = 600.0


class EcmCell:
    """Stateful cell model for the runtime: ``soc`` (fraction), ``v_rc_v`` (V per RC branch).

    ``extrapolating`` is True when the last ``step`` (and any ``terminal_voltage`` after it)
    clamped a table lookup.
    """

    __slots__ = (
        "_cap",
        "_ext",
        "_n",
        "_ocv",
        "_out_stack",
        "_r",
        "_r0",
        "_rc_stack",
        "_tau",
        "extrapolating",
        "params",
        "soc",
        "v_rc_v",
    )

    def __init__(
        self, params: CellParameters, soc: float, v_rc_v: Sequence[float] | None = None
    ) -> None:
        self.params = params
        self.soc = float(soc)
        n = params.n_rc
        if v_rc_v is None:
            self.v_rc_v = [0.0] * n
        else:
            if len(v_rc_v) != n:
                raise ValueError(f"v_rc_v needs {n} values (n_rc), got {len(v_rc_v)}")
            self.v_rc_v = [float(v) for v in v_rc_v]
        self.extrapolating = False
        self._ext = None if params.extensions is None else ExtensionState(params.extensions)
        self._n = n
        self._cap = params.capacity_ah
        self._ocv = params.ocv_v
        self._r0 = params.r0_ohm
        self._r = params.r_rc_ohm
        self._tau = params.tau_rc_s
        rc = self._r + self._tau
        self._rc_stack = stack_if_shared(rc)
        out = (self._ocv, self._r0)
        self._out_stack = stack_if_shared(out)

    def step(self, current_a: float, temp_c: float, dt_s: float) -> None:
        """Advance by ``dt_s`` with ``current_a`` (discharge positive) held over the interval."""
        soc = self.soc
        q, flag = self._cap.lookup(temp_c)
        ext = self._ext
        if ext is not None:
            current_a = ext.cell_current(current_a, dt_s)
            ext.step(current_a, dt_s, q, temp_c)
        v = self.v_rc_v
        n = self._n
        ct = ext if ext is not None and ext.ct_branches > 0 else None
        n_ct = 0 if ct is None else ct.ct_branches
        if self._rc_stack is not None:
            values, f = self._rc_stack.lookup(soc, temp_c)
            for k in range(n):
                g = -dt_s / values[n + k]
                r = values[k]
                u = (current_a if ct is None or k >= n_ct
                     else ct.branch_current(current_a, r, temp_c))
                v[k] = math.exp(g) * v[k] - r * math.expm1(g) * u
        else:
            f = False
            for k in range(n):
                r, fr = self._r[k].lookup(soc, temp_c)
                tau, ft = self._tau[k].lookup(soc, temp_c)
                g = -dt_s / tau
                u = (current_a if ct is None or k >= n_ct
                     else ct.branch_current(current_a, r, temp_c))
                v[k] = math.exp(g) * v[k] - r * math.expm1(g) * u
                f = f or fr or ft
        self.soc = soc - current_a * dt_s / (_SECONDS_PER_HOUR * q)
        self.extrapolating = flag or f

    def terminal_voltage(self, current_a: float, temp_c: float) -> float:
        """Terminal voltage [V] at the present state for ``current_a`` (discharge positive)."""
        soc = self.soc
        ext = self._ext
        if ext is not None:
            current_a = ext.present_current(current_a)
        if self._out_stack is not None:
            (ocv, r0), f = self._out_stack.lookup(soc, temp_c)
        else:
            ocv, _, fo = self._ocv.value_slope(soc, temp_c)
            r0, _, fr = self._r0.value_slope(soc, temp_c)
            f = fo or fr
        if ext is not None and ext.surface_on:
            ocv, fs = self._ocv.lookup(soc - ext.surface_drop, temp_c)
            f = f or fs
        if f:
            self.extrapolating = True
        v = ocv - r0 * current_a - sum(self.v_rc_v)
        if ext is not None:
            v += ext.extra_voltage(current_a, r0, temp_c, soc)
        return v

    @property
    def hysteresis_state(self) -> float:
        """Hysteresis state h ∈ [−1, 1] (0 without the extension)."""
        return 0.0 if self._ext is None else self._ext.h

    @hysteresis_state.setter
    def hysteresis_state(self, h: float) -> None:
        if self._ext is not None:
            self._ext.h = float(h)

    @property
    def surface_soc_drop(self) -> float:
        """Surface-SoC drop Δz [fraction] (0 without the surface-concentration state)."""
        return 0.0 if self._ext is None else self._ext.surface_drop

    def ocv(self, temp_c: float) -> float:
        """Open-circuit voltage [V] at the present SoC."""
        return self._ocv(self.soc, temp_c)


@dataclass(frozen=True)
class SimulationResult:
    """Open-loop simulation output; ``v_rc_v`` has shape (n_rc, N); ``hysteresis`` is h per
    sample, ``surface_soc_drop`` Δz per sample and ``cell_current_a`` the cell current (corrected
    and lagged) per sample (None without the extensions)."""

    voltage_v: FloatArray
    soc: FloatArray
    v_rc_v: FloatArray
    extrapolating: BoolArray
    hysteresis: FloatArray | None = None
    surface_soc_drop: FloatArray | None = None
    cell_current_a: FloatArray | None = None


def _evaluate_group(
    tables: Sequence[Table2D], soc: FloatArray, temp_c: FloatArray
) -> tuple[list[FloatArray], BoolArray]:
    """Evaluate tables, locating each distinct grid only once."""
    cache: dict[object, GridWeights] = {}
    out: list[FloatArray] = []
    flag = np.zeros(soc.shape, dtype=bool)
    for t in tables:
        w = cache.get(t.grid_key)
        if w is None:
            w = t.weights(soc, temp_c)
            cache[t.grid_key] = w
            flag |= w.extrapolating
        out.append(t.evaluate_at(w))
    return out, flag


def first_order_recursion(g: FloatArray, u: FloatArray, v0: float) -> FloatArray:
    """Solve v[k] = e^(−g[k]) v[k−1] + u[k] (v[−1] = v0, g ≥ 0) without a per-sample loop.

    Within blocks whose summed exponent stays below ``_BLOCK_EXPONENT``:
    v[k] = e^(−H[k]) (v_start + Σ_{m≤k} e^(H[m]) u[m]), H the running sum of g in the block.
    Relative rounding ~1e-14; g is capped at the block exponent (e^−600 ≈ 0).
    """
    n = g.size
    out = np.empty(n)
    if n == 0:
        return out
    g = np.minimum(g, _BLOCK_EXPONENT)
    total = np.cumsum(g)
    start = 0
    v_prev = float(v0)
    base = 0.0
    while start < n:
        end = int(np.searchsorted(total, base + _BLOCK_EXPONENT, side="right"))
        end = max(end, start + 1)
        h = np.cumsum(g[start:end])
        e = np.exp(h)
        out[start:end] = (v_prev + np.cumsum(e * u[start:end])) / e
        v_prev = float(out[end - 1])
        base = float(total[end - 1])
        start = end
    return out


def simulate(
    params: CellParameters,
    time_s: ArrayLike,
    current_a: ArrayLike,
    temp_c: ArrayLike,
    soc0: float,
    v_rc0: Sequence[float] | None = None,
    h0: float = 0.0,
    surface_drop0: float = 0.0,
    lag0_a: float | None = None,
) -> SimulationResult:
    """Open-loop response to a current record (discharge positive) — same equations as EcmCell.

    Sample 0 is the initial state (no step); each later sample k advances the state over
    t[k] − t[k−1] with current[k], then evaluates the terminal voltage with current[k].
    ``h0``, ``surface_drop0`` and ``lag0_a`` are the initial hysteresis state, surface-SoC drop
    and lagged cell current [A] (default: settled at the first sample's); used only with
    ``params.extensions``.
    """
    t = np.asarray(time_s, dtype=np.float64)
    i = np.asarray(current_a, dtype=np.float64)
    temp = np.broadcast_to(np.asarray(temp_c, dtype=np.float64), t.shape)
    if t.ndim != 1 or i.shape != t.shape:
        raise ValueError(
            f"time_s and current_a must be 1-D of equal length, got {t.shape} and {i.shape}"
        )
    n_rc = params.n_rc
    v0 = [0.0] * n_rc if v_rc0 is None else [float(v) for v in v_rc0]
    if len(v0) != n_rc:
        raise ValueError(f"v_rc0 needs {n_rc} values (n_rc), got {len(v0)}")
    n = t.size
    dt = np.zeros(n)
    if n > 1:
        dt[1:] = np.diff(t)
        if np.any(dt < 0.0):
            raise ValueError("time_s must be non-decreasing")
    ext = params.extensions
    if ext is not None:
        i = cell_current_vectorised(ext, dt, i, lag0_a)
    q, flag = params.capacity_ah.evaluate_with_flag(temp)
    increments = -i * dt / (_SECONDS_PER_HOUR * q)
    increments[0] = float(soc0)
    soc = np.cumsum(increments)  # sequential, same rounding as the scalar loop
    soc_prev = np.empty(n)
    soc_prev[0] = soc0
    soc_prev[1:] = soc[:-1]

    dyn, f_dyn = _evaluate_group(params.r_rc_ohm + params.tau_rc_s, soc_prev, temp)
    out, f_out = _evaluate_group((params.ocv_v, params.r0_ohm), soc, temp)
    flag = flag | f_out
    flag[1:] |= f_dyn[1:]

    v_rc = np.empty((n_rc, n))
    for k in range(n_rc):
        g = dt / dyn[n_rc + k]
        i_k = (i if ext is None or k >= ext.ct_branches
               else ct_branch_current_vectorised(ext, i, dyn[k], temp))
        u = -dyn[k] * np.expm1(-g) * i_k
        v_rc[k] = first_order_recursion(g, u, v0[k])
    ocv = out[0]
    h = dz = None
    if ext is not None and ext.has_surface:
        dz = surface_drop_vectorised(ext, dt, i, q, surface_drop0, temp)
        w = params.ocv_v.weights(soc - dz, temp)
        ocv = params.ocv_v.evaluate_at(w)
        flag = flag | w.extrapolating
    voltage = ocv - out[1] * i - v_rc.sum(axis=0)
    if ext is not None:
        h = hysteresis_vectorised(ext, dt, i, q, h0) if ext.has_hysteresis else np.zeros(n)
        voltage = voltage + extra_voltage_vectorised(ext, i, out[1], h, temp, soc)
        if dz is None:
            dz = np.zeros(n)
    return SimulationResult(
        voltage_v=voltage, soc=soc, v_rc_v=v_rc, extrapolating=flag, hysteresis=h,
        surface_soc_drop=dz, cell_current_a=None if ext is None else i,
    )


def predict_terminal_voltage(
    params: CellParameters,
    soc: float,
    v_rc_v: Sequence[float],
    current_a: float,
    temp_c: float,
    horizon_s: float,
    surface_drop: float = 0.0,
) -> float:
    """Terminal voltage [V] after holding ``current_a`` for ``horizon_s`` from the present state.

    RC voltages in closed form with R_j, τ_j at the present point; OCV and R0 at the SoC reached
    at the horizon's end (coulomb count with Q(T)); with the surface-concentration state the OCV
    at the surface SoC, Δz relaxed from ``surface_drop`` over the horizon (the limits' prediction,
    ``controller.limits.battery_limits``).
    """
    q = params.capacity_ah(temp_c)
    soc_end = soc - current_a * horizon_s / (_SECONDS_PER_HOUR * q)
    v_sum = 0.0
    for k in range(params.n_rc):
        g = horizon_s / params.tau_rc_s[k](soc, temp_c)
        r = params.r_rc_ohm[k](soc, temp_c)
        v_sum += math.exp(-g) * v_rc_v[k] - r * math.expm1(-g) * current_a
    soc_ocv = soc_end
    if params.extensions is not None and params.extensions.has_surface:
        state = ExtensionState(params.extensions)
        state.surface_drop = surface_drop
        soc_ocv -= state.surface_drop_after(current_a, horizon_s, q, temp_c)
    return params.ocv_v(soc_ocv, temp_c) - params.r0_ohm(soc_end, temp_c) * current_a - v_sum


def soc_from_ocv(params: CellParameters, ocv_v: float, temp_c: float) -> float:
    """SoC fraction whose OCV at ``temp_c`` equals ``ocv_v`` (inverse of the piecewise-linear
    table, clamped to the grid's SoC range; on a flat segment the lowest SoC). For initialising
    SoC from a rested terminal voltage."""
    table = params.ocv_v
    grid = [float(s) for s in table.soc_grid]
    _, _, j, wt, _ = table.locate(grid[0], temp_c)
    nodes = [table.at(k, 0.0, j, wt) for k in range(len(grid) - 1)]
    nodes.append(table.at(len(grid) - 2, 1.0, j, wt) if len(grid) > 1 else nodes[0])
    if ocv_v <= nodes[0] or len(grid) == 1:
        return grid[0]
    for k in range(1, len(grid)):
        if ocv_v <= nodes[k]:
            lo, hi = nodes[k - 1], nodes[k]
            return grid[k - 1] + (grid[k] - grid[k - 1]) * (ocv_v - lo) / (hi - lo)
    return grid[-1]
