"""Quilici et al.'s (2026) first-order endurance-margin rule (its Table 4), as a pure function.

With traction power ∝ v³ (aerodynamic drag dominant), a power gain ΔP/P gives the speed gain
(1 + ΔP/P)^(1/3) − 1 ≈ ΔP/(3P) (Quilici et al.'s (2026) Δv/v ≈ ⅓ ΔP/P), and over a fixed race
distance the endurance time changes to first order by ΔT ≈ −T · Δv/v. Quilici et al. (2026):
14.5 kW, 43.1 km/h, 1791.95 s, +8 % → 15.7 kW, 44.2 km/h (+2.6 %), 1745.36 s
(= 1791.95 × (1 − 0.026), with Δv/v rounded to 2.6 %; unrounded 1745.38 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.errors import InputError


@dataclass(frozen=True)
class MarginResult:
    """Scaled endurance figures (SI-ish units as named)."""

    avg_power_kw: float
    avg_speed_kmh: float
    endurance_time_s: float
    power_gain_fraction: float
    speed_gain_fraction: float
    speed_gain_first_order_fraction: float
    time_gain_s: float
    endurance_time_exact_s: float


def first_order_margin(avg_power_kw: float, avg_speed_kmh: float, endurance_time_s: float,
                       power_gain_fraction: float) -> MarginResult:
    """Apply the rule: average battery power [kW], average speed [km/h], endurance time [s] and
    the power gain as a fraction (0.08 for +8 %)."""
    for key, value in (("avg_power_kw", avg_power_kw), ("avg_speed_kmh", avg_speed_kmh),
                       ("endurance_time_s", endurance_time_s)):
        if not (math.isfinite(value) and value > 0.0):
            raise InputError(f"margin rule: {key} = {value!r}, expected a positive number")
    if not (math.isfinite(power_gain_fraction) and power_gain_fraction > -1.0):
        raise InputError(
            f"margin rule: power_gain_fraction = {power_gain_fraction!r}, expected > −1 "
            "(a fraction: 0.08 for +8 %)")
    gain_v = (1.0 + power_gain_fraction) ** (1.0 / 3.0) - 1.0
    time_s = endurance_time_s * (1.0 - gain_v)
    return MarginResult(
        avg_power_kw=avg_power_kw * (1.0 + power_gain_fraction),
        avg_speed_kmh=avg_speed_kmh * (1.0 + gain_v),
        endurance_time_s=time_s,
        power_gain_fraction=power_gain_fraction,
        speed_gain_fraction=gain_v,
        speed_gain_first_order_fraction=power_gain_fraction / 3.0,
        time_gain_s=time_s - endurance_time_s,
        endurance_time_exact_s=endurance_time_s / (1.0 + gain_v),
    )
