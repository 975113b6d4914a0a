"""Battery current limits over a horizon from the ECM state (cell level, closed form + root find).

The predicted terminal voltage after holding a constant current ``i`` for ``t`` seconds is
``V(i, t) = OCV(s - it/3600Q) - R0 i - Σ_k [e^(-t/τ_k) v_k + R_k (1 - e^(-t/τ_k)) i]``
(the closed form of :func:`controller.battery.ecm.predict_terminal_voltage`). The bound must hold
over the whole horizon: the voltage is checked right after the step (RC voltages not yet moved)
and at the horizon's end; each term is monotone in time, so these two points bound the path.
``V`` falls monotonically with ``i``, so the largest discharge current keeping ``V ≥ V_min`` (and
the largest charge current keeping ``V ≤ V_max``) is the root of ``V(i) - V_bound``, bracketed and
found by a few regula-falsi steps. R0, R_k, τ_k are taken at the more demanding end of the SoC path
(larger R, smaller τ), so the prediction errs on the safe side.

Hot path: the tables are collapsed once per cell temperature (0.1 °C steps, cached) onto one
merged SoC grid, so each evaluation is one bisect and a lerp per table.
"""

from __future__ import annotations

import math
from bisect import bisect_right

from controller.battery.params import CellParameters

_S_PER_H = 3600.0
_ROOT_STEPS = 6
#: A root is accepted when the bound holds with less than this margin [V, cell].
_TOLERANCE_V = 1e-4
_CACHE_SIZE = 16


class _Slice:
    """All tables of a cell at one temperature, on one merged SoC grid: clamped piecewise-linear.

    Each segment is one flat row ``(soc_0, ocv, d_ocv, r0, d_r0, r_1, d_r_1, tau_1, d_tau_1, …)``
    (value at the segment's start and slope per unit SoC), so one bisect serves every table.
    Outside the grid the edge row has zero slopes (clamped).
    """

    __slots__ = ("capacity_ah", "first", "grid", "hi", "last", "lo", "rows")

    def __init__(self, params: CellParameters, temp_c: float) -> None:
        tables = [params.ocv_v, params.r0_ohm]
        for r, tau in zip(params.r_rc_ohm, params.tau_rc_s, strict=True):
            tables += [r, tau]
        grid = sorted({float(x) for t in tables for x in t.soc_grid})
        if len(grid) == 1:
            grid = [grid[0], grid[0] + 1.0]
        columns = [[t(s, temp_c) for s in grid] for t in tables]
        self.grid = grid
        self.lo = grid[0]
        self.hi = grid[-1]
        self.rows: list[tuple[float, ...]] = []
        for i in range(len(grid) - 1):
            row = [grid[i]]
            width = grid[i + 1] - grid[i]
            for col in columns:
                row += [col[i], (col[i + 1] - col[i]) / width]
            self.rows.append(tuple(row))
        self.first = tuple([grid[0], *(x for col in columns for x in (col[0], 0.0))])
        self.last = tuple([grid[-1], *(x for col in columns for x in (col[-1], 0.0))])
        self.capacity_ah = params.capacity_ah(temp_c)

    def row(self, soc: float) -> tuple[float, ...]:
        """The segment row holding ``soc`` (the edge row outside the grid)."""
        if soc <= self.lo:
            return self.first
        if soc >= self.hi:
            return self.last
        return self.rows[bisect_right(self.grid, soc) - 1]


class BatteryHorizonSolver:
    """Largest constant cell current over a horizon that keeps the voltage inside its bounds."""

    def __init__(self, params: CellParameters) -> None:
        self.params = params
        self._n_rc = params.n_rc
        self._cache: dict[float, _Slice] = {}
        self._last_root: dict[tuple[float, bool], float] = {}
        #: whether the voltage bound bound last time, per (horizon, direction)
        self._binding: dict[tuple[float, bool], bool] = {}
        self._r_now = [0.0] * params.n_rc
        self._tau_now = [0.0] * params.n_rc
        self._last_temp_c = math.nan
        self._last_slice = _Slice(params, 25.0)

    def slice_at(self, temp_c: float) -> _Slice:
        """The tables collapsed at ``temp_c`` rounded to 0.1 °C (cached: a new slice only when
        the temperature moves to a new 0.1 °C step; R changes ≈ 0.3 % over such a step)."""
        if temp_c == self._last_temp_c:
            return self._last_slice  # the usual case: round() costs ≈ 0.3 µs
        key = round(temp_c, 1) if temp_c == temp_c else temp_c
        sl = self._cache.get(key)
        if sl is None:
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.clear()
            sl = self._cache[key] = _Slice(self.params, key)
        self._last_temp_c = temp_c
        self._last_slice = sl
        return sl

    def voltage_at(
        self, sl: _Slice, soc: float, v_rc_v: list[float], current_a: float, horizon_s: float
    ) -> float:
        """Predicted terminal voltage [V] at the horizon's end for a constant cell current."""
        now = sl.row(soc)
        d = soc - now[0]
        r_now = self._r_now
        tau_now = self._tau_now
        for k in range(self._n_rc):
            j = 5 + 4 * k
            r_now[k] = now[j] + now[j + 1] * d
            tau_now[k] = now[j + 2] + now[j + 3] * d
        return self._voltage_end(
            sl, soc, v_rc_v, current_a, horizon_s, now[3] + now[4] * d, r_now, tau_now
        )

    def _voltage_end(
        self,
        sl: _Slice,
        soc: float,
        v_rc_v: list[float],
        current_a: float,
        horizon_s: float,
        r0_now: float,
        r_now: list[float],
        tau_now: list[float],
    ) -> float:
        soc_end = soc - current_a * horizon_s / (_S_PER_H * sl.capacity_ah)
        if soc_end <= sl.lo:
            row = sl.first
        elif soc_end >= sl.hi:
            row = sl.last
        else:
            row = sl.rows[bisect_right(sl.grid, soc_end) - 1]
        d = soc_end - row[0]
        r0 = row[3] + row[4] * d
        v = row[1] + row[2] * d - (r0 if r0 > r0_now else r0_now) * current_a
        j = 5
        for k in range(self._n_rc):
            r = row[j] + row[j + 1] * d
            if r < r_now[k]:
                r = r_now[k]
            tau = row[j + 2] + row[j + 3] * d
            if tau > tau_now[k]:
                tau = tau_now[k]
            decay = math.exp(-horizon_s / tau)
            v -= decay * v_rc_v[k] + r * (1.0 - decay) * current_a
            j += 4
        return v

    def solve(
        self,
        soc: float,
        temp_c: float,
        v_rc_v: list[float],
        horizon_s: float,
        bound_v: float,
        discharge: bool,
        cap_a: float,
    ) -> tuple[float, float]:
        """(current [A, ≥ 0 magnitude], voltage at the horizon's end at that current [V]).

        ``discharge``: keep ``V ≥ bound_v``; else charge (negative model current), keep
        ``V ≤ bound_v``. The result is at most ``cap_a``; 0 where the bound is already violated
        at zero current. Warm-started from the previous root of the same horizon and direction
        (the state moves little in one tick): one evaluation in the steady states (the cap when
        the voltage did not bind last tick, the previous root when it did), a few while it moves.
        """
        sl = self.slice_at(temp_c)
        sign = 1.0 if discharge else -1.0
        n_rc = self._n_rc
        v_rc_sum = 0.0
        for k in range(n_rc):
            v_rc_sum += v_rc_v[k]
        now = sl.row(soc)
        d = soc - now[0]
        ocv0 = now[1] + now[2] * d
        r0_0 = now[3] + now[4] * d
        r_now = self._r_now
        tau_now = self._tau_now
        for k in range(n_rc):
            j = 5 + 4 * k
            r_now[k] = now[j] + now[j + 1] * d
            tau_now[k] = now[j + 2] + now[j + 3] * d
        v_end = 0.0
        voltage_end = self._voltage_end

        def excess(mag: float) -> float:
            nonlocal v_end
            i = sign * mag
            v_end = voltage_end(sl, soc, v_rc_v, i, horizon_s, r0_0, r_now, tau_now)
            v_start = ocv0 - r0_0 * i - v_rc_sum
            v = (
                (v_end if v_end < v_start else v_start)
                if discharge
                else (v_end if v_end > v_start else v_start)
            )
            return sign * (v - bound_v)  # ≥ 0 means the bound holds

        key = (horizon_s, discharge)
        guess = self._last_root.get(key, 0.5 * cap_a)
        if not 0.0 < guess < cap_a:
            guess = 0.5 * cap_a
        if self._binding.get(key, False):
            # Binding last tick: the previous root usually still holds to the tolerance, which
            # settles the solve in one evaluation (it is returned only where the bound holds).
            e_g = excess(guess)
            if 0.0 <= e_g < _TOLERANCE_V:
                return guess, v_end
            v_g = v_end
            if e_g < 0.0:
                e_cap = e_g  # monotone: the cap violates the bound at least as much
            else:
                e_cap = excess(cap_a)
                if e_cap >= 0.0:  # monotone: the bound holds for every current up to the cap
                    self._binding[key] = False
                    return cap_a, v_end
        else:
            e_cap = excess(cap_a)
            if e_cap >= 0.0:
                return cap_a, v_end
            e_g = excess(guess)
            v_g = v_end
        self._binding[key] = True
        if e_g >= 0.0:
            lo, e_lo, v_lo = guess, e_g, v_g
            hi, e_hi = cap_a, e_cap
        else:
            hi, e_hi = guess, e_g
            e_lo = excess(0.0)
            if e_lo <= 0.0:
                self._last_root[key] = 0.0
                return 0.0, v_end
            lo, v_lo = 0.0, v_end
        side = 0
        for _ in range(_ROOT_STEPS):
            if e_lo < _TOLERANCE_V or hi - lo < 1e-3:
                break
            x = lo + (hi - lo) * e_lo / (e_lo - e_hi)
            ex = excess(x)
            if ex >= 0.0:
                lo, e_lo, v_lo = x, ex, v_end
                if side == 1:
                    e_hi *= 0.5  # Illinois: keep the bracket shrinking from both sides
                side = 1
            else:
                hi, e_hi = x, ex
                if side == -1:
                    e_lo *= 0.5
                side = -1
        self._last_root[key] = lo
        # Report the conservative side of the bracket: the bound holds at `lo`.
        return lo, v_lo
