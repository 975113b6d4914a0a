"""Real-data blind cases: measured records with one injected effect of known size, sized against a
control run on the same records without it (docs/diagnose.md, "Real records with an injected
effect").

Injections (every record of a case, CAL and VAL alike):

==================  ===========================================  ===============================
effect              injection into the measured record           size expected from the fits
==================  ===========================================  ===============================
current offset      i + e  (the sensor reads e too much)         −(b_inj − b_ctrl) = e
current gain        i · k  (the sensor reads k times the truth)  g_ctrl / g_inj = k
OCV offset          v + c                                        c_inj − c_ctrl = c
capacity fade       v + OCV(1 − q/(f Q)) − OCV(1 − q/Q), q the   f_inj / f_ctrl = f
                    charge counted from the full start
auxiliary load      (vehicle) i + P/v, a constant load P         P_inj − P_ctrl = P
==================  ===========================================  ===============================

The current and voltage injections are exactly what a sensor fault does to a record; the capacity
fade changes the measured voltage by the OCV shift it causes (the record's OCV table), the one
injection that uses a model. Both runs are sized on one structure — the effects either run
named, plus the injected one (forced where the loop did not name it) — so every case has a size.
Gain and capacity fade give the same voltage once the resistances are refitted
(docs/diagnose.md); they are told apart by the IR drop: a gain scales the fitted R0 by 1/k
against the control, a capacity fade leaves it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from controller.battery.tables import Table2D
from sim_harness.diagnose.battery import BatteryFit, BatteryProblem, CellData
from sim_harness.diagnose.core import LoopResult, error_stats, run_loop

#: Accepted size error: this fraction of the injected size.
SIZE_TOLERANCE = 0.2
#: The effect a battery injection stands for, the parameter it is read from, and how a size is
#: derived from the injected and the control fits (see the module docstring).
BATTERY_EFFECTS: dict[str, tuple[str, str, Callable[[float, float], float]]] = {
    "current_offset": ("current_sensor_offset", "current_offset_a", lambda i, c: -(i - c)),
    "current_gain": ("current_sensor_gain", "current_gain", lambda i, c: c / i),
    "ocv_offset": ("ocv_offset", "ocv_offset_v", lambda i, c: i - c),
    "capacity_fade": ("capacity_error", "capacity_factor", lambda i, c: i / c),
}
#: Gain and capacity fade: either name is accepted from the loop (identical voltage).
SOC_SCALE_EFFECTS = ("current_sensor_gain", "capacity_error")
#: The value of each injection when nothing is injected (offsets 0, factors 1).
NEUTRAL = {"current_offset": 0.0, "current_gain": 1.0, "ocv_offset": 0.0, "capacity_fade": 1.0}


def inject_battery(rec: CellData, effect: str, size: float, ocv: Table2D,
                   capacity_ah: float, start_soc: float = 1.0) -> CellData:
    """``rec`` with ``effect`` of ``size`` injected (module docstring); ``ocv`` the OCV table
    (SoC × temperature) of the capacity fade, counted from ``start_soc``."""
    if effect == "current_offset":
        return replace(rec, current_a=rec.current_a + size)
    if effect == "current_gain":
        return replace(rec, current_a=rec.current_a * size)
    if effect == "ocv_offset":
        return replace(rec, voltage_v=rec.voltage_v + size)
    if effect == "capacity_fade":
        dt = np.diff(rec.time_s, prepend=rec.time_s[0])
        q_ah = np.cumsum(rec.current_a * dt) / 3600.0
        z, z_fade = start_soc - q_ah / capacity_ah, start_soc - q_ah / (size * capacity_ah)
        temp = rec.temperature_c
        shift = ocv.evaluate(z_fade, temp) - ocv.evaluate(z, temp)
        return replace(rec, voltage_v=rec.voltage_v + shift)
    raise ValueError(f"unknown injection {effect!r}")


@dataclass
class BlindRow:
    """One injected case against its control."""

    case: str
    effect: str
    injected: float
    fitted: float
    named_control: tuple[str, ...]
    named_injected: tuple[str, ...]
    ok_name: bool
    ok_size: bool
    rmse_control: float  # final validation RMSE of the control run [report unit]
    rmse_baseline: float  # baseline validation RMSE of the injected run
    rmse_final: float  # final validation RMSE of the injected run
    r0_ratio: float = math.nan  # IR drop per measured A, injected / control (gain vs capacity)
    note: str = ""


def _sized(problem: BatteryProblem, result: LoopResult, effects: tuple[str, ...]) -> BatteryFit:
    """The run's final model refitted as ``effects`` (itself when the structure is the same)."""
    final: BatteryFit = result.final
    return final if set(final.effects) == set(effects) else problem.fit(effects, final)


def _final_rmse(problem: Any, result: LoopResult) -> float:
    """Validation RMSE of the final model in the report unit (the score the loop chooses by)."""
    return error_stats(result.final_residual, problem.scale).rmse


def _r0(fit: BatteryFit) -> float:
    """The IR drop per measured ampere: mean R0 × the fitted sensor gain (1 without one) [Ω]."""
    return float(np.mean(fit.params.r0_ohm.values)) * fit.values.get("current_gain", 1.0)


def battery_case(case: str, effect: str, size: float, make_problem: Callable[
        [Sequence[CellData], Sequence[CellData]], BatteryProblem],
                 cal: Sequence[CellData], val: Sequence[CellData], ocv: Table2D,
                 capacity_ah: float, control: tuple[BatteryProblem, LoopResult] | None = None,
                 start_soc: float = 1.0,
                 **loop_kw: Any) -> tuple[BlindRow, tuple[BatteryProblem, LoopResult]]:
    """Run the loop on the control and on the injected records (every record starting at
    ``start_soc``, the capacity fade's reference); the row and the control run (pass it back
    for the next effect on the same records)."""
    if control is None:
        p_ctrl = make_problem(cal, val)
        control = (p_ctrl, run_loop(p_ctrl, **loop_kw))
    p_ctrl, r_ctrl = control
    cal_i = [inject_battery(r, effect, size, ocv, capacity_ah, start_soc) for r in cal]
    val_i = [inject_battery(r, effect, size, ocv, capacity_ah, start_soc) for r in val]
    p_inj = make_problem(cal_i, val_i)
    r_inj = run_loop(p_inj, **loop_kw)
    name, param, size_of = BATTERY_EFFECTS[effect]
    # both sized on one structure: what either run named, plus the effect (forced)
    both = tuple(dict.fromkeys((*r_ctrl.final.effects, *r_inj.final.effects, name)))
    if name in SOC_SCALE_EFFECTS:  # the other one is the same voltage: sized as this one alone
        both = tuple(e for e in both if e == name or e not in SOC_SCALE_EFFECTS)
    f_inj, f_ctrl = _sized(p_inj, r_inj, both), _sized(p_ctrl, r_ctrl, both)
    fitted = size_of(f_inj.values[param], f_ctrl.values[param])
    named = tuple(r_inj.final.effects)
    accepted = SOC_SCALE_EFFECTS if name in SOC_SCALE_EFFECTS else (name,)
    ok_name = any(e in named for e in accepted)
    neutral = NEUTRAL[effect]
    ok_size = abs(fitted - size) <= SIZE_TOLERANCE * abs(size - neutral)
    row = BlindRow(case=case, effect=effect, injected=size, fitted=fitted,
                   named_control=tuple(r_ctrl.final.effects), named_injected=named,
                   ok_name=ok_name, ok_size=ok_size,
                   rmse_control=float(r_ctrl.final_char.stats.rmse),
                   rmse_baseline=float(r_inj.baseline_stats.rmse),
                   rmse_final=float(r_inj.final_char.stats.rmse),
                   r0_ratio=_r0(f_inj) / _r0(f_ctrl), note="; ".join(r_inj.identifiability))
    return row, control


def gain_or_capacity(r0_ratio: float, gain: float) -> str:
    """Which of a gain ``gain`` and a capacity fade the R0 ratio (injected / control) points to:
    a gain moves it to 1/gain, a fade leaves it at 1 (nearer of the two)."""
    return ("current_gain" if abs(r0_ratio - 1.0 / gain) < abs(r0_ratio - 1.0)
            else "capacity_fade")


def format_rows(rows: Sequence[BlindRow], unit: str) -> str:
    """The printed table of the blind cases."""
    out = [f"{'case':<34} {'injection':<15} {'injected':>9} {'fitted':>9} {'size':>4} "
           f"{'named (injected run)':<44} {'name':>4} {'R0 i/c':>7} "
           f"{'VAL RMSE ctrl / base → final':>30} [{unit}]"]
    for r in rows:
        named = ", ".join(r.named_injected) or "—"
        ratio = "" if not math.isfinite(r.r0_ratio) else f"{r.r0_ratio:.3f}"
        out.append(f"{r.case:<34} {r.effect:<15} {r.injected:9.4g} {r.fitted:9.4g} "
                   f"{'ok' if r.ok_size else 'NO':>4} {named:<44} "
                   f"{'ok' if r.ok_name else 'NO':>4} {ratio:>7} "
                   f"{r.rmse_control:10.4g} / {r.rmse_baseline:7.4g} → {r.rmse_final:7.4g}")
        out.append(f"  control run named: {', '.join(r.named_control) or '—'}")
        if r.note:
            out.append(f"  note: {r.note}")
    n = len(rows)
    out.append(f"named {sum(r.ok_name for r in rows)}/{n}, sized within "
               f"{100 * SIZE_TOLERANCE:.0f} % {sum(r.ok_size for r in rows)}/{n}")
    return "\n".join(out)


def vehicle_case(case: str, power_w: float, cal: Sequence[Any], val: Sequence[Any],
                 mass_kg: float, **loop_kw: Any) -> BlindRow:
    """A constant auxiliary load ``power_w`` [W] added to the battery current of every trip
    (i + P/v), the loop run on the control and the injected trips."""
    from sim_harness.diagnose.vehicle import VehicleProblem, VehicleRecord
    from sim_harness.vehicle.signals import trip_signals

    def injected(recs: Sequence[Any]) -> list[Any]:
        out = []
        for rec in recs:
            trip = replace(rec.trip, current_a=rec.trip.current_a + power_w / rec.trip.voltage_v)
            out.append(VehicleRecord(trip, trip_signals(trip)))
        return out

    runs = []
    for c, v in ((list(cal), list(val)), (injected(cal), injected(val))):
        problem = VehicleProblem(c, v, mass_kg)
        result = run_loop(problem, **loop_kw)
        runs.append((problem, result))
    (pc, r_ctrl), (pi, r_inj) = runs
    both = tuple(dict.fromkeys((*r_ctrl.final.effects, *r_inj.final.effects, "auxiliary_load")))
    p_ctrl, p_inj = (float((r.final if set(r.final.effects) == set(both)
                            else p.fit(both, r.final)).params.aux_base_power_w)
                     for p, r in runs)
    rmse_ctrl, rmse_inj = _final_rmse(pc, r_ctrl), _final_rmse(pi, r_inj)
    fitted = p_inj - p_ctrl
    named = tuple(r_inj.final.effects)
    return BlindRow(case=case, effect="auxiliary_load", injected=power_w, fitted=fitted,
                    named_control=tuple(r_ctrl.final.effects), named_injected=named,
                    ok_name="auxiliary_load" in named,
                    ok_size=abs(fitted - power_w) <= SIZE_TOLERANCE * abs(power_w),
                    rmse_control=rmse_ctrl, rmse_baseline=float(r_inj.baseline_stats.rmse),
                    rmse_final=rmse_inj)


def format_detection(rows: Sequence[BlindRow]) -> str:
    """Per injection: the sizes tried on one record set, which the loop named, and the smallest
    named one above which every size tried was named."""
    out = []
    for effect in dict.fromkeys(r.effect for r in rows):
        tried = sorted((r for r in rows if r.effect == effect),
                       key=lambda r: abs(r.injected - NEUTRAL.get(effect, 0.0)))
        marks = ", ".join(f"{r.injected:g}{'' if r.ok_name else ' (not named)'}" for r in tried)
        smallest = None
        for r in reversed(tried):
            if not r.ok_name:
                break
            smallest = r.injected
        out.append(f"{effect}: {marks} → smallest detected: "
                   f"{'none of these' if smallest is None else f'{smallest:g}'}")
    return "\n".join(out)
