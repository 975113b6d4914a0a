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

Voltage margin: the bound is ``V − k·σ_V ≥ V_min`` (``V + k·σ_V ≤ V_max``) at both points, with
``k·σ_V = sqrt(ΔOCV² + (k·σ_model)²)`` (:mod:`controller.battery.voltage_margin`): ``ΔOCV`` is
how far the OCV at the point's SoC (the present SoC right after the step, the SoC reached at the
horizon's end at the horizon's end) moves when the SoC is k·σ_soc lower (higher for the charge
bound), the EKF's SoC uncertainty through the OCV curve; ``σ_model(soc, T, H, i) = a + b·|i|`` is
the model's measured horizon error at the present SoC and the current being tried (a resistance
error b [Ω] × current: the margin grows with the current, so ``V − k·σ_V`` still falls
monotonically with it and the root stays bracketed). The SoC itself is the estimate (no SoC
shift of the whole prediction: the SoC uncertainty enters once, through ΔOCV).

Surface concentration (``extensions.surface_drop_s``; ``controller.battery.extension_state``): the
OCV is felt at the surface SoC z − Δz. Right after the step Δz is the present state Δz₀ (from the
estimator); at the horizon's end Δz relaxes towards κ_s i / (3600 Q) (closed form), κ_s and τ_s at
the slice's temperature (``extensions.surface_activation_k``: Arrhenius, one factor per 0.1 °C
slice, as the tables). Along the path
z(t) − Δz(t) is monotone or concave, so its extreme is at one of the two points checked. The
current lag is taken as settled (the limit is the current the cell carries). The other extensions
stay out of the prediction, as before: the charge-transfer law only lowers the real overpotential
below the linear one (leaving it out errs on the safe side); the hysteresis term, the charge
ratio and its SoC ramp are not predicted either.

Hot path: the tables are collapsed once per cell temperature (0.1 °C steps, cached) onto one
merged SoC grid, so each evaluation is one bisect and a lerp per table.
"""

from __future__ import annotations

import math
from bisect import bisect_right

from controller.battery.extension_state import SECONDS_PER_HOUR, relax, surface_factor
from controller.battery.params import CellParameters
from controller.battery.tables import _locate

_S_PER_H = 3600.0
#: The most regula-falsi steps of one solve. Running out returns the bracket's lower end, where
#: the bound holds (safe, possibly below the stated resolution); the solver's contract test
#: checks that on its random states of every shipped cell the returned current meets the
#: resolution, i.e. the budget sufficed there.
_ROOT_STEPS = 12
#: A root is accepted when the bound holds with less than this excess [V, cell] ...
_TOLERANCE_V = 1e-4
#: ... or when the bracket around it is narrower than this [A, cell].
_BRACKET_A = 1e-3
_CACHE_SIZE = 16


class _Slice:
    """All tables of a cell at one temperature, on one merged SoC grid: clamped piecewise-linear.

    Each segment is one flat row ``(soc_0, ocv, d_ocv, r0, d_r0, r_1, d_r_1, tau_1, d_tau_1, …)``
    (value at the segment's start and slope per unit SoC), so one bisect serves every table.
    Outside the grid the edge row has zero slopes (clamped).
    """

    __slots__ = ("capacity_ah", "first", "grid", "hi", "last", "lo", "rows", "surface_drop_h",
                 "surface_tau_s")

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
        ext = params.extensions
        #: the surface state at this temperature: κ_s(T) / 3600 [h], τ_s(T) [s] (1 s when off)
        if ext is not None and ext.surface_drop_s > 0.0:
            f = surface_factor(ext.surface_activation_k, temp_c)
            self.surface_drop_h = ext.surface_drop_s / SECONDS_PER_HOUR * f
            self.surface_tau_s = ext.surface_tau_s * f
        else:
            self.surface_drop_h = 0.0
            self.surface_tau_s = 1.0

    def row(self, soc: float) -> tuple[float, ...]:
        """The segment row holding ``soc`` (the edge row outside the grid)."""
        if soc <= self.lo:
            return self.first
        if soc >= self.hi:
            return self.last
        return self.rows[bisect_right(self.grid, soc) - 1]


def margin_v(ocv_shift_v: float, k_sigma: float, model_sigma_v: float) -> float:
    """k·σ_V [V]: the OCV shift over k SoC σ and k model σ in quadrature."""
    m = k_sigma * model_sigma_v
    return math.sqrt(ocv_shift_v * ocv_shift_v + m * m)


def _ocv(sl: _Slice, soc: float) -> float:
    """OCV [V] of a slice at ``soc`` (clamped)."""
    row = sl.row(soc)
    return row[1] + row[2] * (soc - row[0])


class _ModelError:
    """σ_model's parts a(soc) [V] and b(soc) [Ω] of one temperature step and horizon, clamped
    piecewise-linear in SoC (``has_slope``: b is not zero everywhere)."""

    __slots__ = ("grid", "has_slope", "horizon_s", "slopes", "temp_c", "values")

    def __init__(self, params: CellParameters, temp_c: float, horizon_s: float) -> None:
        #: the (unrounded) temperature it was last used at, and its horizon (fast path)
        self.temp_c = temp_c
        self.horizon_s = horizon_s
        term = params.voltage_margin
        if term is None or temp_c != temp_c:
            self.grid = [0.0, 1.0]
            self.values = [0.0, 0.0]
            self.slopes = [0.0, 0.0]
            self.has_slope = False
            return
        tables = term.model_error_v + term.resistance_error_ohm
        grid = sorted({float(x) for t in tables for x in t.soc_grid})
        if len(grid) == 1:
            grid = [grid[0], grid[0] + 1.0]
        self.grid = grid
        self.values = [term.sigma_v(s, temp_c, horizon_s) for s in grid]
        self.slopes = [term.resistance_ohm(s, temp_c, horizon_s) for s in grid]
        self.has_slope = any(b != 0.0 for b in self.slopes)

    def at(self, soc: float) -> float:
        """a [V] at ``soc``."""
        return _clamped_lerp(self.grid, self.values, soc)

    def slope_at(self, soc: float) -> float:
        """b [Ω] at ``soc``."""
        if not self.has_slope:
            return 0.0
        return _clamped_lerp(self.grid, self.slopes, soc)


def _clamped_lerp(grid: list[float], values: list[float], x: float) -> float:
    """``values`` over ``grid`` at ``x``: linear between the grid points, clamped outside."""
    j, w, _ = _locate(grid, x)
    return values[j] + (values[j + 1] - values[j]) * w


class BatteryHorizonSolver:
    """Largest constant cell current over a horizon that keeps the voltage inside its bounds."""

    def __init__(self, params: CellParameters) -> None:
        self.params = params
        self._n_rc = params.n_rc
        self._cache: dict[float, _Slice] = {}
        self._error_cache: dict[tuple[float, float], _ModelError] = {}
        self._last_error = _ModelError(params, math.nan, math.nan)
        #: SoC and OCV [V] at the horizon's end of the last ``_voltage_end`` evaluation
        self._end_soc = 0.0
        self._end_ocv = 0.0
        self._last_root: dict[tuple[float, bool], float] = {}
        #: whether the voltage bound bound last time, per (horizon, direction)
        self._binding: dict[tuple[float, bool], bool] = {}
        self._r_now = [0.0] * params.n_rc
        self._tau_now = [0.0] * params.n_rc
        self._last_temp_c = math.nan
        self._last_slice = _Slice(params, 25.0)
        ext = params.extensions
        #: the surface-concentration state is on (its κ_s, τ_s: per slice)
        self._surface_on = ext is not None and ext.surface_drop_s > 0.0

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

    def model_error(self, temp_c: float, horizon_s: float) -> _ModelError:
        """σ_model's tables of the cell file's voltage-margin term (0 without one), collapsed
        per 0.1 °C step and horizon (cached)."""
        last = self._last_error
        if temp_c == last.temp_c and horizon_s == last.horizon_s:
            return last  # the usual case: the published horizon, same temperature
        key = (round(temp_c, 1) if temp_c == temp_c else temp_c, horizon_s)
        table = self._error_cache.get(key)
        if table is None:
            if len(self._error_cache) >= 4 * _CACHE_SIZE:
                self._error_cache.clear()
            table = self._error_cache[key] = _ModelError(self.params, key[0], horizon_s)
        table.temp_c = temp_c
        self._last_error = table
        return table

    def model_sigma_v(self, soc: float, temp_c: float, horizon_s: float, current_a: float = 0.0,
                      ) -> float:
        """σ_model [V] at a cell current ``current_a`` [A] (its magnitude counts)."""
        table = self.model_error(temp_c, horizon_s)
        return table.at(soc) + abs(current_a) * table.slope_at(soc)

    def prediction(
        self,
        soc: float,
        temp_c: float,
        v_rc_v: list[float],
        current_a: float,
        horizon_s: float,
        soc_shift: float,
        surface_drop: float = 0.0,
    ) -> tuple[float, float, float, float]:
        """(V right after the step, V at the horizon's end, and the OCV shift over
        ``soc_shift`` (k·σ_soc, towards lower SoC; negative: higher) at each point's SoC) [V]
        for a constant cell current from the surface-SoC drop ``surface_drop``: what
        :meth:`solve` checks (offline scoring; the margin at a point is
        ``margin_v(|shift|, k, model_sigma_v(soc, T, H, current_a))``)."""
        sl = self.slice_at(temp_c)
        now = sl.row(soc)
        d = soc - now[0]
        v_sum = 0.0
        for k in range(self._n_rc):
            v_sum += v_rc_v[k]
        soc_ocv0 = soc - surface_drop if self._surface_on else soc
        ocv0 = _ocv(sl, soc_ocv0) if self._surface_on else now[1] + now[2] * d
        v_start = ocv0 - (now[3] + now[4] * d) * current_a - v_sum
        v_end = self.voltage_at(sl, soc, v_rc_v, current_a, horizon_s, surface_drop)
        return (
            v_start,
            v_end,
            ocv0 - _ocv(sl, soc_ocv0 - soc_shift),
            self._end_ocv - _ocv(sl, self._end_soc - soc_shift),
        )

    def voltage_at(
        self, sl: _Slice, soc: float, v_rc_v: list[float], current_a: float, horizon_s: float,
        surface_drop: float = 0.0,
    ) -> float:
        """Predicted terminal voltage [V] at the horizon's end for a constant cell current
        (from the surface-SoC drop ``surface_drop``)."""
        now = sl.row(soc)
        d = soc - now[0]
        r_now = self._r_now
        tau_now = self._tau_now
        for k in range(self._n_rc):
            j = 5 + 4 * k
            r_now[k] = now[j] + now[j + 1] * d
            tau_now[k] = now[j + 2] + now[j + 3] * d
        return self._voltage_end(
            sl, soc, v_rc_v, current_a, horizon_s, now[3] + now[4] * d, r_now, tau_now,
            surface_drop,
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
        surface_drop: float,
    ) -> float:
        """V [V] at the horizon's end (module docstring); sets ``_end_soc``/``_end_ocv`` to the
        SoC the OCV is felt at (the surface SoC with the surface state) and that OCV."""
        soc_end = soc - current_a * horizon_s / (_S_PER_H * sl.capacity_ah)
        if soc_end <= sl.lo:
            row = sl.first
        elif soc_end >= sl.hi:
            row = sl.last
        else:
            row = sl.rows[bisect_right(sl.grid, soc_end) - 1]
        d = soc_end - row[0]
        r0 = row[3] + row[4] * d
        if self._surface_on:
            target = sl.surface_drop_h * current_a / sl.capacity_ah
            soc_end -= relax(surface_drop, target, horizon_s, sl.surface_tau_s)
            ocv = _ocv(sl, soc_end)
        else:
            ocv = row[1] + row[2] * d
        self._end_soc = soc_end
        self._end_ocv = ocv
        v = ocv - (r0 if r0 > r0_now else r0_now) * current_a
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
        k_sigma: float = 0.0,
        soc_sigma: float = 0.0,
        surface_drop: float = 0.0,
    ) -> tuple[float, float]:
        """(current [A, ≥ 0 magnitude], voltage at the horizon's end at that current [V], on the
        bound's side of the margin: minus k·σ_V for discharge, plus for charge).

        ``discharge``: keep ``V − k·σ_V ≥ bound_v``; else charge (negative model current), keep
        ``V + k·σ_V ≤ bound_v`` (``k_sigma`` = k, ``soc_sigma`` the EKF's SoC σ; module
        docstring; ``surface_drop`` the estimator's surface-SoC drop Δz₀). The result is at most
        ``cap_a``; 0 where the bound is already violated
        at zero current.

        Contract: a current above 0 holds the bound (its excess, ``V − k·σ_V − bound_v`` for
        discharge, ``bound_v − V − k·σ_V`` for charge, is ≥ 0), and unless it is 0 or ``cap_a``
        or the bracket closed below ``_BRACKET_A`` (1 mA), its excess is below ``_TOLERANCE_V``
        (0.1 mV): the limit is the largest current to that resolution (within the step budget
        ``_ROOT_STEPS``).
        Warm-started from the previous root of the same horizon and direction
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
        soc_ocv0 = soc - surface_drop if self._surface_on else soc
        ocv0 = _ocv(sl, soc_ocv0) if self._surface_on else now[1] + now[2] * d
        r0_0 = now[3] + now[4] * d
        r_now = self._r_now
        tau_now = self._tau_now
        for k in range(n_rc):
            j = 5 + 4 * k
            r_now[k] = now[j] + now[j + 1] * d
            tau_now[k] = now[j + 2] + now[j + 3] * d
        v_end = 0.0
        voltage_end = self._voltage_end
        # SoC k·σ lower (discharge) or higher (charge): the OCV shift it makes is the SoC term.
        shift = sign * k_sigma * soc_sigma
        # σ_model = a + b·|i| at the present SoC: the margin grows with the current tried, so
        # V − margin still falls monotonically with the current and the root stays bracketed.
        if k_sigma > 0.0:
            table = self.model_error(temp_c, horizon_s)
            sm = table.at(soc)
            sb = table.slope_at(soc)
            shift0 = ocv0 - _ocv(sl, soc_ocv0 - shift)
            m_start_fixed = margin_v(shift0, k_sigma, sm)  # the margin without a current part
        else:
            sm = sb = shift0 = m_start_fixed = 0.0

        def excess(mag: float) -> float:
            nonlocal v_end
            i = sign * mag
            v_end = voltage_end(sl, soc, v_rc_v, i, horizon_s, r0_0, r_now, tau_now, surface_drop)
            v_start = ocv0 - r0_0 * i - v_rc_sum
            if k_sigma > 0.0:
                s_i = sm
                m_start = m_start_fixed
                if sb != 0.0:
                    s_i += sb * mag
                    m_start = margin_v(shift0, k_sigma, s_i)
                m_end = margin_v(self._end_ocv - _ocv(sl, self._end_soc - shift), k_sigma, s_i)
            else:
                m_start = m_end = 0.0
            # v_end is reported on the bound's side of the margin (the voltage the power uses)
            if discharge:
                v_end -= m_end
                b = v_start - m_start
                return (v_end if v_end < b else b) - bound_v  # ≥ 0 means the bound holds
            v_end += m_end
            b = v_start + m_start
            return bound_v - (v_end if v_end > b else b)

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
        # The secant's weights: the excesses at lo and hi, halved by the Illinois step; the stop
        # test reads the true excess at lo (e_lo), never a halved weight.
        w_lo = e_lo
        w_hi = e_hi
        side = 0
        for _ in range(_ROOT_STEPS):
            if e_lo < _TOLERANCE_V or hi - lo < _BRACKET_A:
                break
            x = lo + (hi - lo) * w_lo / (w_lo - w_hi)
            ex = excess(x)
            if ex >= 0.0:
                lo, e_lo, w_lo, v_lo = x, ex, ex, v_end
                if side == 1:
                    w_hi *= 0.5  # Illinois: keep the bracket shrinking from both sides
                side = 1
            else:
                hi, w_hi = x, ex
                if side == -1:
                    w_lo *= 0.5
                side = -1
        self._last_root[key] = lo
        # Report the conservative side of the bracket: the bound holds at `lo`.
        return lo, v_lo
