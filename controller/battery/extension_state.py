"""Runtime (plain float) form of the cell extensions: the states and the voltage terms.

The equations are in ``extensions.py``'s docstring; ``EcmCell``, both paths of ``SocEkf``, the
filterpy reference and the limits' horizon prediction call this one implementation (compiled with
the hot path). Per tick: ``cell_current`` (sensor correction, then the current lag), ``step``
(hysteresis and the surface-concentration state), then the measurement terms at the new state.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controller.battery.extensions import CellExtensions

SECONDS_PER_HOUR = 3600.0
KELVIN = 273.15
#: Reference temperature of the charge-transfer voltage V_ct [K] (25 °C).
CT_REF_K = 298.15
#: Absolute temperature floor of V_ct(T) [K]: only garbage input gets near 0 K, and V_ct must
#: stay > 0 (it divides).
CT_MIN_K = 1.0
#: Reference temperature of the surface state's κ_s, τ_s [K] (25 °C).
SURFACE_REF_K = 298.15
#: Absolute temperature range of the surface state's Arrhenius factor [K] (−40 … 80 °C): the
#: cell's plausible range; a temperature outside it takes the nearer end, a nan the cold end (the
#: runtime never passes one: the EKF rejects a step with a non-finite temperature).
SURFACE_MIN_K = 233.15
SURFACE_MAX_K = 353.15


def surface_factor(activation_k: float, temp_c: float) -> float:
    """Arrhenius factor [-] of the surface state's κ_s and τ_s at ``temp_c`` [°C]:
    exp(E_d/R · (1/T − 1/T_ref)), T clamped to [SURFACE_MIN_K, SURFACE_MAX_K], T_ref = 25 °C;
    exactly 1 with ``activation_k`` (E_d/R [K]) = 0."""
    if activation_k == 0.0:
        return 1.0
    t_k = temp_c + KELVIN
    if not t_k >= SURFACE_MIN_K:  # also nan
        t_k = SURFACE_MIN_K
    elif t_k > SURFACE_MAX_K:
        t_k = SURFACE_MAX_K
    return math.exp(activation_k * (1.0 / t_k - 1.0 / SURFACE_REF_K))


def relax(value: float, target: float, dt_s: float, tau_s: float) -> float:
    """A first-order state after ``dt_s`` [s] towards a held ``target`` with time constant
    ``tau_s`` [s] (exact zero-order hold): target + (value − target) e^(−Δt/τ)."""
    g = -dt_s / tau_s
    return math.exp(g) * value - math.expm1(g) * target


class ExtensionState:
    """States: hysteresis ``h`` [-], lagged cell current ``lag_a`` [A] (nan until the first
    current), surface-SoC drop ``surface_drop`` Δz [fraction]. κ_s and τ_s at the last
    temperature seen are cached (the Arrhenius factor is recomputed only when it changes)."""

    def __init__(self, ext: CellExtensions, h0: float = 0.0) -> None:
        self.ext = ext
        self.h = float(h0)
        self._m = float(ext.hysteresis_v)
        self._gamma = ext.hysteresis_rate / SECONDS_PER_HOUR
        self._chg = ext.charge_r0_ratio - 1.0
        self._ct_on = ext.ct_voltage_v > 0.0
        self._ct_v_per_k = ext.ct_voltage_v / CT_REF_K  # V_ct per kelvin [V/K]
        #: leading RC branches driven through the charge-transfer law
        self.ct_branches = int(ext.ct_branches)
        self._gain = float(ext.current_gain)
        self._offset = float(ext.current_offset_a)
        self.lag_on = ext.current_lag_s > 0.0
        self._lag_s = float(ext.current_lag_s)
        self.lag_a = math.nan
        self.surface_on = ext.surface_drop_s > 0.0
        #: κ_s / 3600: steady Δz per (A / Ah) [h]
        self.surface_drop_h = ext.surface_drop_s / SECONDS_PER_HOUR
        self.surface_tau_s = float(ext.surface_tau_s) if self.surface_on else 1.0
        self.surface_drop = 0.0
        self._surface_act_k = float(ext.surface_activation_k) if self.surface_on else 0.0
        #: the temperature [°C] the two below are at, κ_s(T) / 3600 [h] and τ_s(T) [s]
        self._surface_temp_c = 25.0
        self._surface_drop_h_t = self.surface_drop_h
        self._surface_tau_t = self.surface_tau_s
        self._ramp_on = ext.charge_r0_ramp_soc > 0.0
        self._ramp_soc = float(ext.charge_r0_ramp_soc)
        self._rho0 = float(ext.charge_r0_ratio_empty)
        self._ramp_slope = ((ext.charge_r0_ratio - ext.charge_r0_ratio_empty)
                            / ext.charge_r0_ramp_soc if self._ramp_on else 0.0)

    def reset_dynamics(self) -> None:
        """Forget the lag and the surface state (a restart: the cell rested, lag settles at the
        next current)."""
        self.lag_a = math.nan
        self.surface_drop = 0.0

    def cell_current(self, measured_a: float, dt_s: float) -> float:
        """Cell current [A] over a step of ``dt_s`` [s]: the measured current corrected by the
        sensor gain and offset, then lagged (the lag starts settled at its first current)."""
        i = self._gain * measured_a + self._offset
        if not self.lag_on:
            return i
        lag = self.lag_a
        if lag != lag:
            self.lag_a = i
            return i
        lag = relax(lag, i, dt_s, self._lag_s)
        self.lag_a = lag
        return lag

    def present_current(self, measured_a: float) -> float:
        """Cell current [A] at the present state for a measured current (no step): the
        corrected current, or the lag's state once it has one."""
        i = self._gain * measured_a + self._offset
        if not self.lag_on:
            return i
        if self.lag_a != self.lag_a:
            self.lag_a = i
            return i
        return self.lag_a

    def _surface_at(self, temp_c: float) -> None:
        """κ_s(T), τ_s(T) at ``temp_c`` [°C] into the cache (only with an activation)."""
        if self._surface_act_k != 0.0 and temp_c != self._surface_temp_c:
            f = surface_factor(self._surface_act_k, temp_c)
            self._surface_temp_c = temp_c
            self._surface_drop_h_t = self.surface_drop_h * f
            self._surface_tau_t = self.surface_tau_s * f

    def step(self, current_a: float, dt_s: float, capacity_ah: float, temp_c: float) -> None:
        """Advance the hysteresis and surface states with the cell current held over ``dt_s``
        at the cell temperature ``temp_c`` [°C] (the surface state's Arrhenius factor)."""
        if self._m > 0.0 and current_a != 0.0:
            g = self._gamma * abs(current_a) * dt_s / capacity_ah
            s = 1.0 if current_a > 0.0 else -1.0
            self.h = math.exp(-g) * self.h + s * math.expm1(-g)
        if self.surface_on:
            self._surface_at(temp_c)
            target = self._surface_drop_h_t * current_a / capacity_ah
            self.surface_drop = relax(self.surface_drop, target, dt_s, self._surface_tau_t)

    def surface_drop_after(self, current_a: float, horizon_s: float, capacity_ah: float,
                           temp_c: float) -> float:
        """Δz [fraction] after holding the cell current ``current_a`` for ``horizon_s`` [s]
        at ``temp_c`` [°C] from the present state (0 without the state)."""
        if not self.surface_on:
            return 0.0
        self._surface_at(temp_c)
        target = self._surface_drop_h_t * current_a / capacity_ah
        return relax(self.surface_drop, target, horizon_s, self._surface_tau_t)

    def charge_ratio(self, soc: float) -> float:
        """ρ_chg(z) [-]: the charge-direction R0 ratio at SoC ``soc``."""
        if not self._ramp_on:
            return self._chg + 1.0
        w = soc / self._ramp_soc
        if w <= 0.0:
            return self._rho0
        if w >= 1.0:
            return self._rho0 + self._ramp_slope * self._ramp_soc
        return self._rho0 + self._ramp_slope * soc

    def extra_voltage(self, current_a: float, r0_ohm: float, temp_c: float,
                      soc: float = 1.0) -> float:
        """ΔV [V] at the present state for the cell current [A], R0 [Ω], temperature [°C] and
        SoC (the charge ramp's; without a ramp it does not matter)."""
        dv = self._m * self.h
        if current_a < 0.0:
            chg = self.charge_ratio(soc) - 1.0 if self._ramp_on else self._chg
            dv -= chg * r0_ohm * current_a
        if self._ct_on:
            v_ct = self._ct_v_per_k * max(temp_c + KELVIN, CT_MIN_K)
            eta_lin = r0_ohm * current_a
            dv += eta_lin - v_ct * math.asinh(eta_lin / v_ct)
        return dv

    def branch_current(self, current_a: float, r_ohm: float, temp_c: float) -> float:
        """Input current [A] of a branch driven through the charge-transfer law."""
        v_ct = self._ct_v_per_k * max(temp_c + KELVIN, CT_MIN_K)
        return v_ct / r_ohm * math.asinh(r_ohm * current_a / v_ct)

    def d_extra_voltage_d_r0(self, current_a: float, r0_ohm: float, temp_c: float,
                             soc: float = 1.0) -> float:
        """∂ΔV/∂R0 [V/Ω] (the EKF's Jacobian through the R0 table's SoC slope)."""
        if current_a < 0.0:
            chg = self.charge_ratio(soc) - 1.0 if self._ramp_on else self._chg
            d = -chg * current_a
        else:
            d = 0.0
        if self._ct_on:
            x = r0_ohm * current_a / (self._ct_v_per_k * max(temp_c + KELVIN, CT_MIN_K))
            d += current_a * (1.0 - 1.0 / math.sqrt(1.0 + x * x))
        return d

    def d_extra_voltage_d_soc(self, current_a: float, r0_ohm: float, soc: float) -> float:
        """∂ΔV/∂SoC [V] through the charge ramp ρ_chg(z) alone (R0 held)."""
        if not self._ramp_on or current_a >= 0.0 or not 0.0 < soc < self._ramp_soc:
            return 0.0
        return -self._ramp_slope * r0_ohm * current_a
