"""The margin study: scale the record until SoC_min or T_max binds; Quilici et al. (2026), Table 4
figures with the first-order rule and with the full vehicle model."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from controller.thermal.lptn import ThermalNetwork
from controller.thermal.params import MotorThermalParameters
from sim_harness.margin.constraints import LoadProfile, Outcome, PackSetup, evaluate
from sim_harness.margin.lap_model import first_order_profile, scaled_trace
from sim_harness.margin.record import EnduranceRecord
from sim_harness.race_window import RACE_WINDOW_TEXT, race_averages
from sim_harness.vehicle.margin_rule import first_order_margin

SCALE_LO = 0.2
SCALE_HI = 4.0
SCALE_TOL = 1e-3


@dataclass(frozen=True)
class Limits:
    """The study's constraints: SoC floor (fraction) and motor temperature ceiling [°C]."""

    soc_min_fraction: float
    motor_temp_max_c: float

    def binding(self, out: Outcome) -> str | None:
        """Name of the violated constraint (SoC first), None when both hold."""
        if out.soc_min_fraction < self.soc_min_fraction:
            return "SoC_min"
        if out.motor_temp_max_c > self.motor_temp_max_c:
            return "T_max"
        return None


@dataclass(frozen=True)
class ScaleResult:
    """Largest admissible power scale, the constraint that stops it, and the outcome there."""

    scale: float
    binding: str  # "SoC_min", "T_max" or "none up to SCALE_HI"
    outcome: Outcome


def find_binding_scale(outcome_of: Callable[[float], Outcome], limits: Limits,
                       lo: float = SCALE_LO, hi: float = SCALE_HI,
                       tol: float = SCALE_TOL) -> ScaleResult:
    """Bisection for the largest scale in [lo, hi] whose outcome satisfies ``limits`` (both
    constraints grow monotonically with the scale)."""
    out_hi = outcome_of(hi)
    if limits.binding(out_hi) is None:
        return ScaleResult(hi, f"none up to ×{hi:g}", out_hi)
    out_lo = outcome_of(lo)
    if limits.binding(out_lo) is not None:
        return ScaleResult(lo, f"{limits.binding(out_lo)} (already at ×{lo:g})", out_lo)
    bind = limits.binding(out_hi) or ""
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        out = outcome_of(mid)
        b = limits.binding(out)
        if b is None:
            lo, out_lo = mid, out
        else:
            hi, bind = mid, b
    return ScaleResult(lo, bind, out_lo)


@dataclass(frozen=True)
class Column:
    """One column of Table 4."""

    avg_battery_power_kw: float
    motor_temp_max_c: float
    avg_speed_kmh: float
    endurance_time_s: float
    soc_min_pct: float
    pack_current_peak_a: float
    power_scale: float
    binding: str


@dataclass(frozen=True)
class MarginStudy:
    """The record's figures and the two scaled columns."""

    source: str
    record: Column
    record_model: Column  # the models re-run on the unscaled record (k = 1)
    first_order: Column
    full_model: Column
    #: the full vehicle model at the first-order column's power scale (same ΔP: rule vs model)
    full_model_same_scale: Column
    limits: Limits
    measured_soc_min_pct: float
    measured_motor_temp_max_c: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


def _race_power_kw(profile: LoadProfile, race: np.ndarray) -> float:
    t = float(np.sum(profile.dt_s[race]))
    return float(np.sum(profile.power_w[race] * profile.dt_s[race])) / t / 1000.0


def run_study(rec: EnduranceRecord, pack: PackSetup,
              thermal: MotorThermalParameters | ThermalNetwork, limits: Limits,
              vehicle: Any) -> MarginStudy:
    """Both scalings on ``rec`` (``vehicle``: VehicleParameters of the longitudinal model)."""
    race = rec.in_race
    t0 = float(rec.motor_temp_c[0])
    avg = race_averages(rec.time_s, rec.speed_mps, rec.pack_power_w, race)
    race_time, dist_m = avg.race_time_s, avg.distance_m
    p_avg, v_avg = avg.battery_power_kw, avg.speed_kmh
    base = evaluate(first_order_profile(rec, 1.0), pack, thermal, t0)
    record = Column(p_avg, float(np.max(rec.motor_temp_c)), v_avg, race_time,
                    float(np.min(rec.soc_pct)), float(np.max(rec.pack_current_a)), 1.0, "")
    record_model = Column(p_avg, base.motor_temp_max_c, v_avg, race_time,
                          100.0 * base.soc_min_fraction, base.pack_current_peak_a, 1.0, "")

    fo = find_binding_scale(lambda k: evaluate(first_order_profile(rec, k), pack, thermal, t0),
                            limits)
    rule = first_order_margin(p_avg, v_avg, race_time, fo.scale - 1.0)
    first = Column(p_avg * fo.scale, fo.outcome.motor_temp_max_c, rule.avg_speed_kmh,
                   rule.endurance_time_s, 100.0 * fo.outcome.soc_min_fraction,
                   fo.outcome.pack_current_peak_a, fo.scale, fo.binding)

    unit = scaled_trace(rec, vehicle, 1.0)

    def full_column(scale: float, out: Outcome, binding: str) -> Column:
        tr = scaled_trace(rec, vehicle, scale)
        # ratio to the model's own ×1 run (exact by construction; guards discretisation)
        time_s = race_time * tr.race_time_s / unit.race_time_s
        return Column(_race_power_kw(tr.profile, race), out.motor_temp_max_c,
                      dist_m / time_s * 3.6, time_s, 100.0 * out.soc_min_fraction,
                      out.pack_current_peak_a, scale, binding)

    fm = find_binding_scale(lambda k: evaluate(scaled_trace(rec, vehicle, k).profile, pack,
                                               thermal, t0), limits)
    full = full_column(fm.scale, fm.outcome, fm.binding)
    same_out = evaluate(scaled_trace(rec, vehicle, fo.scale).profile, pack, thermal, t0)
    same = full_column(fo.scale, same_out, limits.binding(same_out) or "none")
    return MarginStudy(source=rec.source, record=record, record_model=record_model,
                       first_order=first, full_model=full, full_model_same_scale=same,
                       limits=limits,
                       measured_soc_min_pct=record.soc_min_pct,
                       measured_motor_temp_max_c=record.motor_temp_max_c)


def _gain_pct(new: float, old: float) -> str:
    return f"{100.0 * (new / old - 1.0):+.1f} %"


def format_table(s: MarginStudy, pack_current_limit_a: float | None = None) -> str:
    """Quilici et al. (2026), Table 4 layout, first-order rule and full vehicle model side by side
    (markdown). ``pack_current_limit_a``: the controller's pack discharge cap, flagged when a scaled
    peak exceeds it (the study's two constraints do not include it)."""
    r, m, f, v = s.record, s.record_model, s.first_order, s.full_model
    rows = [
        "| Variable | Record | First-order rule | Gain | Full vehicle model | Gain |",
        "|---|---:|---:|---:|---:|---:|",
        f"| Average battery power (kW) | {r.avg_battery_power_kw:.2f} | "
        f"{f.avg_battery_power_kw:.2f} | "
        f"{_gain_pct(f.avg_battery_power_kw, r.avg_battery_power_kw)}"
        f" | {v.avg_battery_power_kw:.2f} | "
        f"{_gain_pct(v.avg_battery_power_kw, r.avg_battery_power_kw)} |",
        f"| Maximum motor temperature (°C) | {m.motor_temp_max_c:.1f} | {f.motor_temp_max_c:.1f} |"
        f" {f.motor_temp_max_c - m.motor_temp_max_c:+.1f} °C | {v.motor_temp_max_c:.1f} | "
        f"{v.motor_temp_max_c - m.motor_temp_max_c:+.1f} °C |",
        f"| Average speed (km/h) | {r.avg_speed_kmh:.2f} | {f.avg_speed_kmh:.2f} | "
        f"{_gain_pct(f.avg_speed_kmh, r.avg_speed_kmh)} | {v.avg_speed_kmh:.2f} | "
        f"{_gain_pct(v.avg_speed_kmh, r.avg_speed_kmh)} |",
        f"| Endurance time (s) | {r.endurance_time_s:.2f} | {f.endurance_time_s:.2f} | "
        f"{f.endurance_time_s - r.endurance_time_s:+.1f} s | {v.endurance_time_s:.2f} | "
        f"{v.endurance_time_s - r.endurance_time_s:+.1f} s |",
        f"| Minimum SoC (%) | {m.soc_min_pct:.1f} | {f.soc_min_pct:.1f} | | "
        f"{v.soc_min_pct:.1f} | |",
        f"| Peak pack current (A) | {m.pack_current_peak_a:.0f} | {f.pack_current_peak_a:.0f} | |"
        f" {v.pack_current_peak_a:.0f} | |",
        f"| Power scale, binding constraint | ×1 | ×{f.power_scale:.3f}, {f.binding} | | "
        f"×{v.power_scale:.3f}, {v.binding} | |",
    ]
    q = s.full_model_same_scale
    notes = (
        f"At the first-order column's scale ×{f.power_scale:.3f} the full vehicle model gives "
        f"{q.avg_speed_kmh:.2f} km/h ({_gain_pct(q.avg_speed_kmh, r.avg_speed_kmh)}), "
        f"{q.endurance_time_s:.2f} s ({q.endurance_time_s - r.endurance_time_s:+.1f} s), "
        f"{q.motor_temp_max_c:.1f} °C, SoC {q.soc_min_pct:.1f} % — the rule's P ∝ v³ against "
        "the lap.\n\n"
        f"Constraints: SoC ≥ {100 * s.limits.soc_min_fraction:.0f} %, motor ≤ "
        f"{s.limits.motor_temp_max_c:.0f} °C. Average power, average speed and endurance time "
        f"{RACE_WINDOW_TEXT} (the simulator summary's definition); record column: temperature, "
        "SoC and current re-run through the "
        f"controller's models on the unscaled record (measured: max motor "
        f"{s.measured_motor_temp_max_c:.1f} °C, min SoC {s.measured_soc_min_pct:.1f} %).")
    if pack_current_limit_a is not None:
        over = [name for name, c in (("first-order", f), ("full-model", v))
                if c.pack_current_peak_a > pack_current_limit_a]
        if over:
            notes += (f" The {' and '.join(over)} peak pack current exceeds the configured "
                      f"pack_discharge_max_a = {pack_current_limit_a:.0f} A, which the controller "
                      "would enforce: there the margin is an upper bound.")
    return "\n".join(rows) + "\n\n" + notes
