"""Effects beyond the n-RC tables that the residual loop (``powerctl diagnose battery``) can add.

All are neutral at their defaults (the plain ECM). Cell level, discharge current positive::

    i_cell   = gain · i_measured + offset                      (current sensor correction) [A]
    h[k]     = e^(−g) h[k−1] − (1 − e^(−g)) sign(i),  g = γ |i| Δt / (3600 Q)   (one-state
               hysteresis, Plett; h ∈ [−1, 1], −1 after discharge, +1 after charge)
    ΔV       = M h − (ρ_chg − 1) R0 min(i, 0) + R0 i − V_ct(T) asinh(R0 i / V_ct(T))
    i_j      = (V_ct(T) / R_j) asinh(R_j i / V_ct(T))     input of RC branch j < n_ct, else i
    V_ct(T)  = V_ct,25 · max(T + 273.15, 1) / 298.15

and the terminal voltage is the n-RC model's voltage (with i_cell, and i_j driving the first
n_ct branches) plus ΔV. ``ρ_chg`` is the ratio of the charge-direction to the discharge-direction
ohmic resistance. With ``ct_voltage_v`` > 0 the table overpotentials follow a Butler–Volmer-like
law (effect ``current_dependent_resistance``): the ohmic drop R0 i becomes V_ct asinh(R0 i /
V_ct), and the first ``ct_rc_branches`` RC branches (the table's own, not the added slow ones)
are driven by the current whose linear drop R_j i_j equals V_ct asinh(R_j i / V_ct) in steady
state. Each keeps its table value as its small-signal resistance (same slope at small current)
and grows only logarithmically at large current; the exchange current V_ct / R follows the
tables, so it falls in the cold with the tables' own temperature law, and V_ct (``ct_voltage_v``
at 25 °C) scales with the absolute temperature like the thermal voltage 2RT/(αF). One parameter
serves every temperature. The RC transitions stay linear in the branch voltages (the input is
nonlinear), so the EKF's state Jacobian is unchanged.
End-of-discharge effects (all off at their defaults)::

    i_cell[k] = e^(−Δt/τ_lag) i_cell[k−1] + (1 − e^(−Δt/τ_lag)) i_corr[k]      (current lag)
    Δz[k]     = e^(−Δt/τ_s(T)) Δz[k−1] + (1 − e^(−Δt/τ_s(T))) κ_s(T) i_cell[k] / (3600 Q)
    OCV felt  = OCV(z − Δz, T)                                         (surface concentration)
    κ_s(T), τ_s(T) = κ_s, τ_s × exp(E_d/R · (1/T − 1/T_ref)),  T_ref = 25 °C   (activation)
    ρ_chg(z)  = ρ_0 + (ρ_chg − ρ_0) min(max(z, 0) / z_ramp, 1)          (charge ramp, z_ramp > 0)

``current_lag_s`` (τ_lag) is a first-order lag of the corrected measured current ``i_corr`` on top
of any pure delay of the measurement chain; it starts settled at the first current the model sees,
and the lagged current is the cell current of everything downstream (SoC, branches, R0, ΔV).
``surface_drop_s`` (κ_s) and ``surface_tau_s`` (τ_s) form a solid-phase diffusion state: Δz is how
far the particle surface SoC sits below the bulk SoC z under discharge (above it under charge;
steady state Δz = κ_s · i / (3600 Q), the charge the current draws in κ_s seconds), relaxing with
τ_s; the cell feels the OCV at the surface SoC, where the curve is steep near empty. It starts at
0 (a rested cell). ``surface_activation_k`` (E_d/R [K], 0: off) makes both κ_s and τ_s
thermally activated like the solid-phase diffusivity D(T) they scale with (κ_s, τ_s ∝ 1/D):
the keys hold their 25 °C values, T is the cell temperature of the step, clamped to −40 … 80 °C
(``extension_state.surface_factor``). ``charge_r0_ramp_soc`` (z_ramp) turns the
charge-direction ratio into a function of SoC, from ``charge_r0_ratio_empty`` (ρ_0) at SoC 0
to ``charge_r0_ratio`` at z_ramp and above.
``apply_vectorised`` (numpy, fitting) and ``ExtensionState`` (``extension_state.py``, plain floats,
runtime, compiled) implement the same equations; a test checks they agree.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.battery.extension_state import (
    CT_MIN_K,
    CT_REF_K,
    KELVIN,
    SECONDS_PER_HOUR,
    SURFACE_MAX_K,
    SURFACE_MIN_K,
    SURFACE_REF_K,
    ExtensionState,
)

FloatArray = NDArray[np.float64]

_SECONDS_PER_HOUR = SECONDS_PER_HOUR
#: Smallest non-zero ``ct_voltage_v`` [V] (a thermal-voltage scale; below it the law is a step).
CT_VOLTAGE_MIN_V = 1e-4
_CT_MIN_K = CT_MIN_K
#: Largest ``surface_activation_k`` [K] (E_d ≈ 166 kJ/mol: beyond any solid-phase diffusion).
SURFACE_ACTIVATION_MAX_K = 20000.0
#: Smallest surface time constant τ_s [s]: with the temperature law at its largest factor
#: τ_s(T) must stay a positive float (the diagnose fit searches 5–900 s).
SURFACE_TAU_MIN_S = 1e-3


@dataclass(frozen=True)
class CellExtensions:
    """Parameters of the extra effects (SI units; defaults are neutral)."""

    hysteresis_v: float = 0.0  # M [V]
    hysteresis_rate: float = 0.0  # γ [-], per unit of charge fraction
    charge_r0_ratio: float = 1.0  # ρ_chg = R0,charge / R0,discharge [-]
    ct_voltage_v: float = 0.0  # V_ct at 25 °C [V]; 0: linear overpotentials
    ct_rc_branches: int = 0  # n_ct, leading RC branches driven through the law [-]
    current_gain: float = 1.0  # [-]
    current_offset_a: float = 0.0  # [A]
    charge_r0_ratio_empty: float = 1.0  # ρ_0, the charge ratio at SoC 0 (with the ramp) [-]
    charge_r0_ramp_soc: float = 0.0  # z_ramp [fraction]; 0: ρ_chg constant
    current_lag_s: float = 0.0  # τ_lag [s]; 0: no lag
    surface_drop_s: float = 0.0  # κ_s [s]; 0: no surface-concentration state
    surface_tau_s: float = 0.0  # τ_s [s] (> 0 with κ_s > 0)
    surface_activation_k: float = 0.0  # E_d/R [K] of κ_s and τ_s; 0: the same at every T

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"extensions.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"extensions.{f.name} must be finite, got {value!r}")
        if self.hysteresis_v < 0.0 or self.hysteresis_rate < 0.0:
            raise ValueError("extensions: hysteresis_v, hysteresis_rate must be ≥ 0")
        if self.ct_voltage_v != 0.0 and not self.ct_voltage_v >= CT_VOLTAGE_MIN_V:
            raise ValueError(f"extensions.ct_voltage_v must be 0 (off) or ≥ {CT_VOLTAGE_MIN_V} V, "
                             f"got {self.ct_voltage_v}")
        if self.ct_rc_branches < 0 or self.ct_rc_branches != int(self.ct_rc_branches):
            raise ValueError("extensions.ct_rc_branches must be a whole number ≥ 0, got "
                             f"{self.ct_rc_branches}")
        object.__setattr__(self, "ct_rc_branches", int(self.ct_rc_branches))
        if self.charge_r0_ratio <= 0.0 or self.current_gain <= 0.0:
            raise ValueError("extensions: charge_r0_ratio, current_gain must be > 0")
        self._check_end_of_discharge()

    def _check_end_of_discharge(self) -> None:
        """Ranges of the end-of-discharge keys (module docstring)."""
        if not self.charge_r0_ratio_empty > 0.0:
            raise ValueError("extensions.charge_r0_ratio_empty must be > 0, got "
                             f"{self.charge_r0_ratio_empty}")
        if not 0.0 <= self.charge_r0_ramp_soc <= 1.0:
            raise ValueError("extensions.charge_r0_ramp_soc must be 0 (no ramp) or a SoC "
                             f"fraction in (0, 1], got {self.charge_r0_ramp_soc}")
        for key in ("current_lag_s", "surface_drop_s", "surface_tau_s"):
            if getattr(self, key) < 0.0:
                raise ValueError(f"extensions.{key} must be ≥ 0 s, got {getattr(self, key)}")
        if self.surface_drop_s > 0.0 and not self.surface_tau_s >= SURFACE_TAU_MIN_S:
            raise ValueError(f"extensions.surface_tau_s must be ≥ {SURFACE_TAU_MIN_S:g} s when "
                             f"surface_drop_s > 0 (got surface_tau_s = {self.surface_tau_s})")
        if not 0.0 <= self.surface_activation_k <= SURFACE_ACTIVATION_MAX_K:
            raise ValueError("extensions.surface_activation_k must be 0 (off) or an E_d/R in (0, "
                             f"{SURFACE_ACTIVATION_MAX_K:g}] K, got {self.surface_activation_k}")
        if self.surface_activation_k > 0.0 and not self.surface_drop_s > 0.0:
            raise ValueError("extensions.surface_activation_k needs surface_drop_s > 0 (the "
                             "surface state it scales), got surface_drop_s = "
                             f"{self.surface_drop_s}")

    @property
    def has_hysteresis(self) -> bool:
        """True when the hysteresis state matters."""
        return self.hysteresis_v > 0.0

    @property
    def ct_branches(self) -> int:
        """RC branches driven through the charge-transfer law (0 when the law is off)."""
        return self.ct_rc_branches if self.ct_voltage_v > 0.0 else 0

    @property
    def has_lag(self) -> bool:
        """True when the current lag is on."""
        return self.current_lag_s > 0.0

    @property
    def has_surface(self) -> bool:
        """True when the surface-concentration state is on."""
        return self.surface_drop_s > 0.0

    @property
    def has_charge_ramp(self) -> bool:
        """True when the charge-direction ratio changes with SoC."""
        return self.charge_r0_ramp_soc > 0.0

    def to_dict(self) -> dict[str, float]:
        """JSON-ready dict (the end-of-discharge keys only when not neutral, so that a file
        without them is written as before)."""
        neutral = CellExtensions()
        return {k: (v if isinstance(v, int) else float(v)) for k, v in asdict(self).items()
                if k not in END_OF_DISCHARGE_KEYS or v != getattr(neutral, k)}

    @classmethod
    def from_dict(cls, data: Any) -> CellExtensions:
        """Inverse of ``to_dict``; ValueError (one line) on unknown keys or bad values."""
        if not isinstance(data, dict):
            raise ValueError(f"extensions must be an object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        extra = sorted(set(data) - known)
        if extra:
            raise ValueError(f"extensions: unknown key '{extra[0]}' (expected {sorted(known)})")
        return cls(**data)


#: Keys of the end-of-discharge effects (written only when set).
END_OF_DISCHARGE_KEYS = ("charge_r0_ratio_empty", "charge_r0_ramp_soc", "current_lag_s",
                         "surface_drop_s", "surface_tau_s", "surface_activation_k")


def cell_current_a(ext: CellExtensions, measured_current_a: Any) -> Any:
    """Measured current [A] corrected by the sensor gain and offset (float or array)."""
    return ext.current_gain * measured_current_a + ext.current_offset_a


def cell_current_vectorised(ext: CellExtensions, dt_s: FloatArray, measured_current_a: FloatArray,
                            lag0_a: float | None = None) -> FloatArray:
    """Cell current [A] per sample: the corrected measured current, lagged by τ_lag (sample 0
    holds ``lag0_a``, default its own corrected current: settled)."""
    from controller.battery.ecm import first_order_recursion

    i = cell_current_a(ext, measured_current_a)
    if not ext.has_lag:
        return np.asarray(i, dtype=np.float64)
    g = dt_s / ext.current_lag_s
    g[0] = 0.0
    start = float(i[0]) if lag0_a is None else float(lag0_a)
    return first_order_recursion(g, -np.expm1(-g) * i, start)


def surface_factor_vectorised(ext: CellExtensions, temp_c: FloatArray) -> FloatArray | float:
    """The surface state's Arrhenius factor per sample (``extension_state.surface_factor``),
    1.0 (a scalar) without an activation."""
    a = ext.surface_activation_k
    if a == 0.0:
        return 1.0
    t_k = np.asarray(temp_c, dtype=np.float64) + KELVIN
    t_k = np.where(t_k >= SURFACE_MIN_K, np.minimum(t_k, SURFACE_MAX_K), SURFACE_MIN_K)
    return np.asarray(np.exp(a * (1.0 / t_k - 1.0 / SURFACE_REF_K)), dtype=np.float64)


def surface_drop_vectorised(ext: CellExtensions, dt_s: FloatArray, current_a: FloatArray,
                            capacity_ah: FloatArray, dz0: float = 0.0,
                            temp_c: FloatArray | None = None) -> FloatArray:
    """Surface-SoC drop Δz per sample (sample 0 keeps ``dz0``; sample k: the cell current[k]
    over dt[k], Q[k], the cell temperature[k] [°C], needed with an activation) [fraction]."""
    from controller.battery.ecm import first_order_recursion

    if ext.surface_activation_k != 0.0 and temp_c is None:
        raise ValueError("surface_drop_vectorised: the surface activation needs the temperature")
    f = surface_factor_vectorised(ext, temp_c) if temp_c is not None else 1.0
    g = dt_s / (ext.surface_tau_s * f)
    g[0] = 0.0
    target = (ext.surface_drop_s * f) * current_a / (_SECONDS_PER_HOUR * capacity_ah)
    return first_order_recursion(g, -np.expm1(-g) * target, dz0)


def charge_ratio_vectorised(ext: CellExtensions, soc: FloatArray) -> FloatArray:
    """ρ_chg(z) per sample (constant ``charge_r0_ratio`` without the ramp)."""
    if not ext.has_charge_ramp:
        return np.full(np.shape(soc), ext.charge_r0_ratio)
    w = np.minimum(np.maximum(soc, 0.0) / ext.charge_r0_ramp_soc, 1.0)
    rho0 = ext.charge_r0_ratio_empty
    return np.asarray(rho0 + (ext.charge_r0_ratio - rho0) * w, dtype=np.float64)


def hysteresis_vectorised(
    ext: CellExtensions,
    dt_s: FloatArray,
    current_a: FloatArray,
    capacity_ah: FloatArray,
    h0: float = 0.0,
) -> FloatArray:
    """Hysteresis state h per sample (sample 0 keeps ``h0``; sample k: current[k] over dt[k])."""
    from controller.battery.ecm import first_order_recursion

    g = ext.hysteresis_rate * np.abs(current_a) * dt_s / (_SECONDS_PER_HOUR * capacity_ah)
    g[0] = 0.0
    u = np.sign(current_a) * np.expm1(-g)  # −(1 − e^(−g)) sign(i)
    return first_order_recursion(g, u, h0)


_KELVIN = KELVIN
_CT_REF_K = CT_REF_K


def extra_voltage_vectorised(
    ext: CellExtensions, current_a: FloatArray, r0_ohm: FloatArray, h: FloatArray,
    temp_c: FloatArray, soc: FloatArray | None = None,
) -> FloatArray:
    """ΔV [V] (module docstring) for the cell current, R0 per sample, the hysteresis state,
    the cell temperature [°C] and the SoC (needed with the charge ramp)."""
    dv = ext.hysteresis_v * h
    if ext.has_charge_ramp:
        if soc is None:
            raise ValueError("extra_voltage_vectorised: the charge ramp needs the SoC")
        rho = charge_ratio_vectorised(ext, soc)
        dv = dv - (rho - 1.0) * r0_ohm * np.minimum(current_a, 0.0)
    elif ext.charge_r0_ratio != 1.0:
        dv = dv - (ext.charge_r0_ratio - 1.0) * r0_ohm * np.minimum(current_a, 0.0)
    if ext.ct_voltage_v > 0.0:
        v_ct = ext.ct_voltage_v * np.maximum(np.asarray(temp_c) + _KELVIN, _CT_MIN_K) / _CT_REF_K
        eta_lin = r0_ohm * current_a
        dv = dv + eta_lin - v_ct * np.arcsinh(eta_lin / v_ct)
    return np.asarray(dv, dtype=np.float64)


def ct_branch_current_vectorised(ext: CellExtensions, current_a: FloatArray, r_ohm: FloatArray,
                                 temp_c: FloatArray) -> FloatArray:
    """Input current [A] of a branch driven through the charge-transfer law (module docstring),
    for the cell current, the branch's R per sample and the cell temperature [°C]."""
    v_ct = ext.ct_voltage_v * np.maximum(np.asarray(temp_c) + _KELVIN, _CT_MIN_K) / _CT_REF_K
    return np.asarray(v_ct / r_ohm * np.arcsinh(r_ohm * current_a / v_ct), dtype=np.float64)


__all__ = [
    "END_OF_DISCHARGE_KEYS",
    "CellExtensions",
    "ExtensionState",
    "cell_current_a",
    "cell_current_vectorised",
    "charge_ratio_vectorised",
    "ct_branch_current_vectorised",
    "extra_voltage_vectorised",
    "hysteresis_vectorised",
    "surface_drop_vectorised",
    "surface_factor_vectorised",
]
