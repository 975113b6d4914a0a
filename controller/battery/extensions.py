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
``apply_vectorised`` (numpy, fitting) and ``ExtensionState`` (plain floats, runtime) implement the
same equations; a test checks they agree.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_SECONDS_PER_HOUR = 3600.0
#: Smallest non-zero ``ct_voltage_v`` [V] (a thermal-voltage scale; below it the law is a step).
CT_VOLTAGE_MIN_V = 1e-4
#: Absolute temperature floor of V_ct(T) [K]: only garbage input gets near 0 K, and V_ct must
#: stay > 0 (it divides).
_CT_MIN_K = 1.0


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

    @property
    def has_hysteresis(self) -> bool:
        """True when the hysteresis state matters."""
        return self.hysteresis_v > 0.0

    @property
    def ct_branches(self) -> int:
        """RC branches driven through the charge-transfer law (0 when the law is off)."""
        return self.ct_rc_branches if self.ct_voltage_v > 0.0 else 0

    def to_dict(self) -> dict[str, float]:
        """JSON-ready dict."""
        return {k: (v if isinstance(v, int) else float(v)) for k, v in asdict(self).items()}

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


def cell_current_a(ext: CellExtensions, measured_current_a: Any) -> Any:
    """Measured current [A] corrected by the sensor gain and offset (float or array)."""
    return ext.current_gain * measured_current_a + ext.current_offset_a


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


_KELVIN = 273.15
_CT_REF_K = 298.15


def extra_voltage_vectorised(
    ext: CellExtensions, current_a: FloatArray, r0_ohm: FloatArray, h: FloatArray,
    temp_c: FloatArray,
) -> FloatArray:
    """ΔV [V] (module docstring) for the cell current, R0 per sample, the hysteresis state and
    the cell temperature [°C]."""
    dv = ext.hysteresis_v * h
    if ext.charge_r0_ratio != 1.0:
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


class ExtensionState:
    """Runtime (plain float) form: hysteresis state ``h`` and the voltage term ΔV."""

    __slots__ = ("_chg", "_ct_on", "_ct_v_per_k", "_gamma", "_m", "ct_branches", "ext", "h")

    def __init__(self, ext: CellExtensions, h0: float = 0.0) -> None:
        self.ext = ext
        self.h = float(h0)
        self._m = ext.hysteresis_v
        self._gamma = ext.hysteresis_rate / _SECONDS_PER_HOUR
        self._chg = ext.charge_r0_ratio - 1.0
        self._ct_on = ext.ct_voltage_v > 0.0
        self._ct_v_per_k = ext.ct_voltage_v / _CT_REF_K  # V_ct per kelvin [V/K]
        #: leading RC branches driven through the charge-transfer law
        self.ct_branches = ext.ct_branches

    def step(self, current_a: float, dt_s: float, capacity_ah: float) -> None:
        """Advance the hysteresis state with the cell current held over ``dt_s``."""
        if self._m <= 0.0 or current_a == 0.0:
            return
        g = self._gamma * abs(current_a) * dt_s / capacity_ah
        s = 1.0 if current_a > 0.0 else -1.0
        self.h = math.exp(-g) * self.h + s * math.expm1(-g)

    def extra_voltage(self, current_a: float, r0_ohm: float, temp_c: float) -> float:
        """ΔV [V] at the present state for the cell current [A] and temperature [°C]."""
        dv = self._m * self.h
        if current_a < 0.0:
            dv -= self._chg * r0_ohm * current_a
        if self._ct_on:
            v_ct = self._ct_v_per_k * max(temp_c + _KELVIN, _CT_MIN_K)
            eta_lin = r0_ohm * current_a
            dv += eta_lin - v_ct * math.asinh(eta_lin / v_ct)
        return dv

    def branch_current(self, current_a: float, r_ohm: float, temp_c: float) -> float:
        """Input current [A] of a branch driven through the charge-transfer law."""
        v_ct = self._ct_v_per_k * max(temp_c + _KELVIN, _CT_MIN_K)
        return v_ct / r_ohm * math.asinh(r_ohm * current_a / v_ct)

    def d_extra_voltage_d_r0(self, current_a: float, r0_ohm: float, temp_c: float) -> float:
        """∂ΔV/∂R0 [V/Ω] (the EKF's Jacobian through the R0 table's SoC slope)."""
        d = -self._chg * current_a if current_a < 0.0 else 0.0
        if self._ct_on:
            x = r0_ohm * current_a / (self._ct_v_per_k * max(temp_c + _KELVIN, _CT_MIN_K))
            d += current_a * (1.0 - 1.0 / math.sqrt(1.0 + x * x))
        return d
