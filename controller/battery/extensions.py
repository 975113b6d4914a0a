"""Effects beyond the n-RC tables that the residual loop (``powerctl diagnose battery``) can add.

All are neutral at their defaults (the plain ECM). Cell level, discharge current positive::

    i_cell   = gain · i_measured + offset                      (current sensor correction) [A]
    h[k]     = e^(−g) h[k−1] − (1 − e^(−g)) sign(i),  g = γ |i| Δt / (3600 Q)   (one-state
               hysteresis, Plett; h ∈ [−1, 1], −1 after discharge, +1 after charge)
    ΔV       = M h − (ρ_chg − 1) R0 min(i, 0) − V_bv s_bv asinh(i / I_bv)
    s_bv     = R0(SoC, T) / R0_ref   when R0_ref = ``bv_r0_ref_ohm`` > 0, else 1

and the terminal voltage is the n-RC model's voltage (with i_cell) plus ΔV. ``ρ_chg`` is the ratio
of the charge-direction to the discharge-direction ohmic resistance; the Butler–Volmer-like term
makes the resistance fall with current (its small-signal part V_bv/I_bv adds to R0); with
``bv_r0_ref_ohm`` set, its magnitude follows the ohmic resistance table (the charge-transfer
overpotential rises in the cold with the same Arrhenius-like law as R0), so one parameter set
serves every temperature.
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


@dataclass(frozen=True)
class CellExtensions:
    """Parameters of the extra effects (SI units; defaults are neutral)."""

    hysteresis_v: float = 0.0  # M [V]
    hysteresis_rate: float = 0.0  # γ [-], per unit of charge fraction
    charge_r0_ratio: float = 1.0  # ρ_chg = R0,charge / R0,discharge [-]
    bv_voltage_v: float = 0.0  # V_bv [V]
    bv_current_a: float = 1.0  # I_bv [A]
    current_gain: float = 1.0  # [-]
    current_offset_a: float = 0.0  # [A]
    bv_r0_ref_ohm: float = 0.0  # R0_ref [Ω]; 0: V_bv constant, > 0: V_bv × R0(SoC, T) / R0_ref

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"extensions.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"extensions.{f.name} must be finite, got {value!r}")
        if (self.hysteresis_v < 0.0 or self.hysteresis_rate < 0.0 or self.bv_voltage_v < 0.0
                or self.bv_r0_ref_ohm < 0.0):
            raise ValueError("extensions: hysteresis_v, hysteresis_rate, bv_voltage_v, "
                             "bv_r0_ref_ohm must be ≥ 0")
        if self.charge_r0_ratio <= 0.0 or self.bv_current_a <= 0.0 or self.current_gain <= 0.0:
            raise ValueError("extensions: charge_r0_ratio, bv_current_a, current_gain must be > 0")

    @property
    def has_hysteresis(self) -> bool:
        """True when the hysteresis state matters."""
        return self.hysteresis_v > 0.0

    def to_dict(self) -> dict[str, float]:
        """JSON-ready dict."""
        return {k: float(v) for k, v in asdict(self).items()}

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


def extra_voltage_vectorised(
    ext: CellExtensions, current_a: FloatArray, r0_ohm: FloatArray, h: FloatArray
) -> FloatArray:
    """ΔV [V] (module docstring) for the cell current, R0 per sample and the hysteresis state."""
    dv = ext.hysteresis_v * h
    if ext.charge_r0_ratio != 1.0:
        dv = dv - (ext.charge_r0_ratio - 1.0) * r0_ohm * np.minimum(current_a, 0.0)
    if ext.bv_voltage_v > 0.0:
        v_bv = (ext.bv_voltage_v * r0_ohm / ext.bv_r0_ref_ohm if ext.bv_r0_ref_ohm > 0.0
                else ext.bv_voltage_v)
        dv = dv - v_bv * np.arcsinh(current_a / ext.bv_current_a)
    return np.asarray(dv, dtype=np.float64)


class ExtensionState:
    """Runtime (plain float) form: hysteresis state ``h`` and the voltage term ΔV."""

    __slots__ = ("_bv_i", "_bv_r0", "_bv_v", "_chg", "_gamma", "_m", "ext", "h")

    def __init__(self, ext: CellExtensions, h0: float = 0.0) -> None:
        self.ext = ext
        self.h = float(h0)
        self._m = ext.hysteresis_v
        self._gamma = ext.hysteresis_rate / _SECONDS_PER_HOUR
        self._chg = ext.charge_r0_ratio - 1.0
        self._bv_v = ext.bv_voltage_v
        self._bv_i = ext.bv_current_a
        # V_bv per ohm of R0 when the term follows the R0 table, else 0
        self._bv_r0 = ext.bv_voltage_v / ext.bv_r0_ref_ohm if ext.bv_r0_ref_ohm > 0.0 else 0.0

    def step(self, current_a: float, dt_s: float, capacity_ah: float) -> None:
        """Advance the hysteresis state with the cell current held over ``dt_s``."""
        if self._m <= 0.0 or current_a == 0.0:
            return
        g = self._gamma * abs(current_a) * dt_s / capacity_ah
        s = 1.0 if current_a > 0.0 else -1.0
        self.h = math.exp(-g) * self.h + s * math.expm1(-g)

    def extra_voltage(self, current_a: float, r0_ohm: float) -> float:
        """ΔV [V] at the present state for the cell current."""
        dv = self._m * self.h
        if current_a < 0.0:
            dv -= self._chg * r0_ohm * current_a
        if self._bv_v > 0.0:
            v_bv = self._bv_r0 * r0_ohm if self._bv_r0 > 0.0 else self._bv_v
            dv -= v_bv * math.asinh(current_a / self._bv_i)
        return dv
