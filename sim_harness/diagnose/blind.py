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
capacity fade       v + V_f − V: V the control model's voltage,  f_inj / f_ctrl = f
                    V_f the same with f × its capacity
current lag         v ← first-order low-pass of v, τ = d (an     τ_inj − τ_ctrl = d
                    RC filter on the voltage sense line)
auxiliary load      (vehicle) i + P/v, a constant load P         P_inj − P_ctrl = P
==================  ===========================================  ===============================

The current and voltage injections are exactly what a sensor fault does to a record (the lag:
an anti-aliasing RC filter of time constant d on the voltage channel, run on the record's samples
with the recursion the model runs — for the linear parts of the model it is the model's current
lag of τ = d exactly, since a linear filter commutes with them; a pure time skew between the
channels is a measurement chain's ``current_delay_s``, given to the loop, not diagnosed); the
capacity fade changes the measured voltage by what a fraction f of the capacity changes in the
control model's voltage (its OCV, its surface state near empty, its SoC-dependent tables), the
one injection that uses a model. The loop runs on the injected records twice:

* from the plain baseline (everything refitted): the records' own effects — a capacity-like
  drift of several per cent, the end-of-discharge knee, the temperature rise — compete with the
  injection for the same signatures, and the name shows the injection only where it is larger
  than they are. The injected and the control run are sized on one structure — the effects
  either named, plus the injected one (forced where the loop did not name it);
* from the **control's fitted model held fixed** (``--params`` with the control's saved file:
  an earlier diagnosis of the same cell, the way a sensor fault is looked for on a car): the
  records' own effects are already in that model, so what is left is the injection, and every
  effect of the vocabulary is a candidate on top of it (a sensor offset adds to the model's
  own offset, a gain multiplies its gain). Its size is the forced fit of the effect on the
  injected records against the same fit on the clean records (the control model's own reading
  of the effect). Because that model's resistances are not refitted, a gain also scales the IR
  drop and a capacity fade does not: the loop itself tells them apart there, and only the
  exact name is accepted.

Each case is also named **relative to the control** (``relative_mark``): of the loop's first
round, the candidate ``core.relative_choice`` picks — one whose validation cut on the injected
records exceeds its cut on the clean ones by the paired test (the control run's own first round:
no extra fit) — marked exact, twin, wrong or nothing.

From the plain baseline gain and capacity fade give the same voltage once the resistances are
refitted (docs/diagnose.md): either name is accepted, and they are told apart by the IR drop:
a gain scales the IR drop per measured ampere (R0 × fitted gain) by 1/k against the control, a
capacity fade leaves it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.battery.ecm import first_order_recursion, simulate
from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D
from sim_harness.diagnose.battery import BatteryFit, BatteryProblem, CellData
from sim_harness.diagnose.core import (
    ALPHA,
    MIN_GAIN_BATTERY,
    CandidateScore,
    FloatArray,
    LoopResult,
    critical_t,
    error_stats,
    improvement,
    relative_choice,
    run_loop,
)

#: Accepted size error: this fraction of the injected size.
SIZE_TOLERANCE = 0.2
#: The effect a battery injection stands for, the parameter it is read from, and how a size is
#: derived from the injected and the control fits (see the module docstring).
BATTERY_EFFECTS: dict[str, tuple[str, str, Callable[[float, float], float]]] = {
    "current_offset": ("current_sensor_offset", "current_offset_a", lambda i, c: -(i - c)),
    "current_gain": ("current_sensor_gain", "current_gain", lambda i, c: c / i),
    "ocv_offset": ("ocv_offset", "ocv_offset_v", lambda i, c: i - c),
    "capacity_fade": ("capacity_error", "capacity_factor", lambda i, c: i / c),
    "current_lag": ("current_lag", "current_lag_s", lambda i, c: i - c),
}
#: Gain and capacity fade: twins (nearly the same voltage); the twin of the injected one is
#: accepted only where the separability test says the records cannot tell them apart.
SOC_SCALE_EFFECTS = ("current_sensor_gain", "capacity_error")
#: The value of each injection when nothing is injected (offsets 0, factors 1).
NEUTRAL = {"current_offset": 0.0, "current_gain": 1.0, "ocv_offset": 0.0, "capacity_fade": 1.0,
           "current_lag": 0.0}


def inject_battery(rec: CellData, effect: str, size: float, ocv: Table2D,
                   capacity_ah: float, soc_path: FloatArray | None = None,
                   shift_v: FloatArray | None = None) -> CellData:
    """``rec`` with ``effect`` of ``size`` injected (module docstring; a current lag of ``size``
    seconds as the voltage channel's first-order low-pass); the capacity fade shifts the voltage
    by ``shift_v`` when given (``fade_shifts``: what the control model does with a fraction f
    of its capacity), else by OCV(z_f) − OCV(z) (``ocv``: SoC × temperature), z the cell's SoC
    over the record (``soc_path``; default coulomb counting of ``rec`` from full) and
    z_f = z0 − (z0 − z)/f the SoC with a fraction f of the capacity."""
    if effect == "current_offset":
        return replace(rec, current_a=rec.current_a + size)
    if effect == "current_gain":
        return replace(rec, current_a=rec.current_a * size)
    if effect == "ocv_offset":
        return replace(rec, voltage_v=rec.voltage_v + size)
    if effect == "current_lag":  # v[k] = a v[k−1] + (1 − a) v_cell[k], a = e^(−Δt/d), settled
        g = np.diff(rec.time_s, prepend=rec.time_s[0]) / size
        g[0] = 0.0
        return replace(rec, voltage_v=first_order_recursion(g, -np.expm1(-g) * rec.voltage_v,
                                                            float(rec.voltage_v[0])))
    if effect == "capacity_fade":
        if shift_v is not None:
            return replace(rec, voltage_v=rec.voltage_v + shift_v)
        if soc_path is None:
            dt = np.diff(rec.time_s, prepend=rec.time_s[0])
            soc_path = 1.0 - np.cumsum(rec.current_a * dt) / 3600.0 / capacity_ah
        z = np.asarray(soc_path, dtype=float)
        z_fade = z[0] - (z[0] - z) / size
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
    ok_name: bool  # the injected run named it (or its equivalent) and the control did not
    ok_size: bool
    rmse_control: float  # final validation RMSE of the control run [report unit]
    rmse_baseline: float  # baseline validation RMSE of the injected run
    rmse_final: float  # final validation RMSE of the injected run
    r0_ratio: float = math.nan  # IR drop per measured A, injected / control (gain vs capacity)
    note: str = ""
    #: the loop on the injected records from the control's fitted model held fixed: the
    #: effects it added, whether the injected one (its exact name) is among them, its final
    #: validation RMSE, and the size from the forced fit against the clean records'
    added_on_control: tuple[str, ...] = ()
    ok_name_on_control: bool = False
    rmse_on_control: float = math.nan
    fitted_on_control: float = math.nan
    ok_size_on_control: bool = False
    #: gain vs capacity fade (those injections): the two-sided test of the two forced fits'
    #: validation errors, t (positive: the injected effect's fit is the better) and whether
    #: the records separate them, from the baseline and on the control's model
    twin_t: float = math.nan
    separable: bool | None = None
    twin_t_on_control: float = math.nan
    separable_on_control: bool | None = None
    #: the twin was named where the test says the records cannot separate the two
    twin_ok: bool = False
    #: from the baseline: the effect (or its twin where inseparable) named in both runs — the
    #: records carry an effect of the same kind — and the size from the two fits within the
    #: tolerance (``both_sized``); shown, not counted as found: on the same records a paired
    #: difference recovers an invertible injection at any size, so it is no evidence the loop
    #: would see the injection without the control
    both_ok: bool = False
    twin_ok_on_control: bool = False
    #: effects the loop listed as indistinguishable from the ones it named (either start)
    tied_injected: tuple[str, ...] = ()
    tied_on_control: tuple[str, ...] = ()
    #: the clean control records run from the control's own model held fixed: what the loop
    #: added there (each one a false positive of that start)
    added_on_clean: tuple[str, ...] = ()
    #: named relative to the control (``core.relative_choice`` on the first round): the
    #: effect whose gain on the injected records exceeds its gain on the clean ones by the
    #: paired test ("" for none), from the plain baseline and from the control's model
    relative: str = ""
    relative_on_control: str = ""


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


def fade_shifts(problem: BatteryProblem, fit: BatteryFit, factor: float
                ) -> tuple[list[FloatArray], list[FloatArray]]:
    """Per CAL and VAL record: the voltage of ``fit``'s model with ``factor`` × its capacity
    less its voltage, from the same start SoC — the capacity fade as the control model sees it
    (OCV, the surface state and the SoC-dependent tables alike) [V]."""
    cap = fit.params.capacity_ah
    faded = replace(fit.params, capacity_ah=Table1D(cap.temp_grid_c, cap.values * factor))

    def shift(rec: CellData, soc0: float) -> FloatArray:
        runs = [simulate(p, rec.time_s, rec.current_a, rec.temperature_c, soc0).voltage_v
                for p in (faded, fit.params)]
        return np.asarray(runs[0] - runs[1], dtype=float)

    return ([shift(r, s0) for r, s0 in zip(problem.cals, problem.cal_start_socs(fit),
                                           strict=True)],
            [shift(r, s0) for r, s0 in zip(problem.vals, fit.soc0_vals or (fit.soc0_val,),
                                           strict=True)])


#: Builds a battery problem from CAL, VAL and a given model (None: the plain baseline).
MakeProblem = Callable[[Sequence[CellData], Sequence[CellData], CellParameters | None],
                       BatteryProblem]


#: The control run of a record set: its problem and loop result from the plain baseline, and
#: the loop on the same clean records from that run's fitted model held fixed (a false-positive
#: check: anything it adds is not in the records as an injection).
Control = tuple[BatteryProblem, LoopResult, BatteryProblem, LoopResult]


def _forced(problem: BatteryProblem, effects: tuple[str, ...], start: BatteryFit) -> BatteryFit:
    """``effects`` fitted from ``start`` (forced, whatever the loop named)."""
    return problem.fit(effects, start)


def twin_test(problem: BatteryProblem, start: BatteryFit, rest: tuple[str, ...],
              effect: str) -> tuple[float, bool]:
    """Separability of a gain and a capacity fade: ``effect`` (one of ``SOC_SCALE_EFFECTS``)
    and its twin, each fitted with ``rest`` from ``start``; the t of the effect's validation
    error against the twin's (``core.improvement``'s t from the twin's residual to
    the effect's: positive, the effect fits better) and whether the records separate them (|t|
    above the two-sided point of ``ALPHA``)."""
    twin = next(e for e in SOC_SCALE_EFFECTS if e != effect)
    rest = tuple(e for e in rest if e not in SOC_SCALE_EFFECTS)
    fit_e, fit_t = (_forced(problem, (*rest, e), start) for e in (effect, twin))
    test = improvement(problem.residual(fit_t), problem.residual(fit_e))
    return test.t, abs(test.t) > critical_t(ALPHA / 2.0, test.df)


def _tied(result: LoopResult) -> tuple[str, ...]:
    """The effects the loop listed as indistinguishable from those it named."""
    return tuple(dict.fromkeys(k for s in result.steps for k in s.indistinguishable))


def control_run(make_problem: MakeProblem, cal: Sequence[CellData], val: Sequence[CellData],
                **loop_kw: Any) -> Control:
    """The control of a record set (``Control``)."""
    p_ctrl = make_problem(cal, val, None)
    r_ctrl = run_loop(p_ctrl, **loop_kw)
    p_clean = make_problem(cal, val, r_ctrl.final.params)
    return p_ctrl, r_ctrl, p_clean, run_loop(p_clean, **loop_kw)


def battery_case(case: str, effect: str, size: float, make_problem: MakeProblem,
                 cal: Sequence[CellData], val: Sequence[CellData], ocv: Table2D,
                 capacity_ah: float, control: Control | None = None,
                 plots: Path | None = None,
                 **loop_kw: Any) -> tuple[BlindRow, Control]:
    """Run the loop on the control, on the injected records from the plain baseline, and on
    the injected records from the control's fitted model held fixed (``loop_kw``: ``run_loop``'s
    options, ``min_gain`` by default ``MIN_GAIN_BATTERY``, the step-swap pass on by default); the
    row and the control run
    (``control_run``; pass it back for the next effect on the same records). The capacity
    fade is the control model's own (``fade_shifts``). ``plots``: the residual plots
    (before/after each step, ``sim_harness.diagnose.plots``) of both injected runs go under
    this folder."""
    loop_kw = {"intervals": False, "min_gain": MIN_GAIN_BATTERY, "swap": True, **loop_kw}
    if control is None:
        control = control_run(make_problem, cal, val, **loop_kw)
    p_ctrl, r_ctrl, p_clean, r_clean = control
    shifts: tuple[Sequence[FloatArray | None], Sequence[FloatArray | None]] = (
        fade_shifts(p_ctrl, r_ctrl.final, size) if effect == "capacity_fade"
        else ([None] * len(cal), [None] * len(val)))
    cal_i = [inject_battery(r, effect, size, ocv, capacity_ah, shift_v=d)
             for r, d in zip(cal, shifts[0], strict=True)]
    val_i = [inject_battery(r, effect, size, ocv, capacity_ah, shift_v=d)
             for r, d in zip(val, shifts[1], strict=True)]
    p_inj = make_problem(cal_i, val_i, None)
    r_inj = run_loop(p_inj, **loop_kw)
    model = r_ctrl.final.params
    p_top = make_problem(cal_i, val_i, model)
    r_top = run_loop(p_top, **loop_kw)
    if plots is not None:
        from sim_harness.diagnose.plots import residual_plots

        slug = re.sub(r"[^A-Za-z0-9]+", "_", f"{case} {effect} {size:g}").strip("_")
        residual_plots(p_inj, r_inj, plots / slug / "from_baseline")
        residual_plots(p_top, r_top, plots / slug / "on_control_model")
    name, param, size_of = BATTERY_EFFECTS[effect]
    on_top = size_of(_forced(p_top, (name,), r_top.baseline).values[param],
                     _forced(p_clean, (name,), r_clean.baseline).values[param])
    # both sized on one structure: what either run named, plus the effect (forced)
    both = tuple(dict.fromkeys((*r_ctrl.final.effects, *r_inj.final.effects, name)))
    if name in SOC_SCALE_EFFECTS:  # the other one is the same voltage: sized as this one alone
        both = tuple(e for e in both if e == name or e not in SOC_SCALE_EFFECTS)
    f_inj, f_ctrl = _sized(p_inj, r_inj, both), _sized(p_ctrl, r_ctrl, both)
    fitted = size_of(f_inj.values[param], f_ctrl.values[param])
    named, added = tuple(r_inj.final.effects), tuple(r_top.final.effects)
    gain_kw = {"min_gain": loop_kw["min_gain"], "alpha": loop_kw.get("alpha", ALPHA)}
    rel = relative_choice(_first_round(r_inj), r_inj.baseline_residual, _first_round(r_ctrl),
                          r_ctrl.baseline_residual, **gain_kw)
    rel_top = relative_choice(_first_round(r_top), r_top.baseline_residual,
                              _first_round(r_clean), r_clean.baseline_residual, **gain_kw)
    twin: dict[str, Any] = {"twin_t": math.nan, "separable": None, "twin_t_on_control": math.nan,
            "separable_on_control": None, "twin_ok": False, "twin_ok_on_control": False}
    if name in SOC_SCALE_EFFECTS:
        other = next(e for e in SOC_SCALE_EFFECTS if e != name)
        t_b, sep_b = twin_test(p_inj, r_inj.final, r_inj.final.effects, name)
        t_c, sep_c = twin_test(p_top, r_top.baseline, (), name)
        in_ctrl = any(e in r_ctrl.final.effects for e in SOC_SCALE_EFFECTS)
        twin = {"twin_t": t_b, "separable": sep_b, "twin_t_on_control": t_c,
                "separable_on_control": sep_c,
                "twin_ok": other in named and name not in named and not sep_b and not in_ctrl,
                "twin_ok_on_control": other in added and name not in added and not sep_c}
    # named because of the injection: in the injected run, not already in the control
    ok_name = name in named and name not in r_ctrl.final.effects
    neutral = NEUTRAL[effect]

    def within(value: float) -> bool:
        return abs(value - size) <= SIZE_TOLERANCE * abs(size - neutral)

    both_ok = (not ok_name and not twin["twin_ok"]
               and both_sized(named_in_both(name, named, r_ctrl.final.effects,
                                            twin["separable"]), size, fitted, neutral))

    row = BlindRow(case=case, effect=effect, injected=size, fitted=fitted,
                   named_control=tuple(r_ctrl.final.effects), named_injected=named,
                   ok_name=ok_name, ok_size=within(fitted), both_ok=both_ok,
                   rmse_control=_final_rmse(p_ctrl, r_ctrl),
                   rmse_baseline=float(r_inj.baseline_stats.rmse),
                   rmse_final=_final_rmse(p_inj, r_inj),
                   r0_ratio=_r0(f_inj) / _r0(f_ctrl), note="; ".join(r_inj.identifiability),
                   added_on_control=added,
                   ok_name_on_control=name in added,
                   rmse_on_control=_final_rmse(p_top, r_top),
                   fitted_on_control=on_top, ok_size_on_control=within(on_top),
                   tied_injected=_tied(r_inj), tied_on_control=_tied(r_top),
                   added_on_clean=tuple(r_clean.final.effects),
                   relative=rel.effect if rel is not None else "",
                   relative_on_control=rel_top.effect if rel_top is not None else "", **twin)
    return row, control


def both_sized(named_both: bool, size: float, fitted: float, neutral: float) -> bool:
    """The ``both`` mark: named in both runs (``named_in_both``), something injected (``size``
    not ``neutral``) and the size against the control (``fitted``) within ``SIZE_TOLERANCE`` of
    it."""
    fault = abs(size - neutral)
    return named_both and fault > 0.0 and abs(fitted - size) <= SIZE_TOLERANCE * fault


def named_in_both(name: str, injected: Sequence[str], control: Sequence[str],
                  separable: bool | None) -> bool:
    """The injected run named ``name`` (or, a gain or a fade, its twin where the records cannot
    separate the two: ``separable`` False) and the control run named it too (a gain or a fade:
    either of the two, the same voltage on the clean records): the records carry an effect of
    the injection's kind, and only the size against the control can show the injection."""
    if name not in SOC_SCALE_EFFECTS:
        return name in injected and name in control
    in_injected = name in injected or (separable is False
                                       and any(e in SOC_SCALE_EFFECTS for e in injected))
    return in_injected and any(e in SOC_SCALE_EFFECTS for e in control)


def _first_round(result: LoopResult) -> list[CandidateScore]:
    """The candidates the loop fitted from its start (empty when it stopped at the noise floor
    before trying any: then nothing is named relative to the control)."""
    return list(result.rounds[0]) if result.rounds else []


def relative_mark(row: BlindRow, on_control: bool) -> str:
    """Named relative to the control: exact, twin (the twin where the records cannot separate
    the two), wrong (another effect), nothing."""
    got = row.relative_on_control if on_control else row.relative
    name = BATTERY_EFFECTS.get(row.effect, (row.effect,))[0]
    separable = row.separable_on_control if on_control else row.separable
    if not got:
        return "nothing"
    if got == name:
        return "exact"
    if name in SOC_SCALE_EFFECTS and got in SOC_SCALE_EFFECTS and separable is False:
        return "twin"
    return "wrong"


RELATIVE_MARKS = ("exact", "twin", "wrong", "nothing")


def gain_or_capacity(r0_ratio: float, gain: float) -> str:
    """Which of a gain ``gain`` and a capacity fade the R0 ratio (injected / control) points to:
    a gain moves it to 1/gain, a fade leaves it at 1 (nearer of the two)."""
    return ("current_gain" if abs(r0_ratio - 1.0 / gain) < abs(r0_ratio - 1.0)
            else "capacity_fade")


def _name_mark(row: BlindRow) -> str:
    """From the baseline: ok (the exact name, not in the control); twin (the twin, where the
    records cannot separate the two); both (named in both runs and the size against the
    control within the tolerance: not counted as found, ``BlindRow.both_ok``); ctrl (named in
    both runs, the size off); NO."""
    if row.ok_name:
        return "ok"
    if row.twin_ok:
        return "twin"
    if row.both_ok:
        return "both"
    name = BATTERY_EFFECTS.get(row.effect, (row.effect,))[0]
    return "ctrl" if name in row.named_injected else "NO"


def _top_mark(row: BlindRow) -> str:
    """On the control's model: ok (the exact name added), twin (where inseparable), NO."""
    return "ok" if row.ok_name_on_control else "twin" if row.twin_ok_on_control else "NO"


def _separable(flag: bool | None, t: float) -> str:
    """"separable (t = …)", "not separable (t = …)" or "" (not a gain or fade)."""
    return "" if flag is None else f"{'' if flag else 'not '}separable (t = {t:.2f})"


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
                   f"{_name_mark(r):>4} {ratio:>7} "
                   f"{r.rmse_control:10.4g} / {r.rmse_baseline:7.4g} → {r.rmse_final:7.4g}")
        out.append(f"  control run named: {', '.join(r.named_control) or '—'}")
        if r.tied_injected:
            out.append(f"  indistinguishable from those named: {', '.join(r.tied_injected)}")
        if r.separable is not None:
            out.append(f"  gain vs fade from the baseline: {_separable(r.separable, r.twin_t)}")
        if math.isfinite(r.rmse_on_control):
            out.append(f"  from the control's model: added "
                       f"{', '.join(r.added_on_control) or '—'} ({_top_mark(r)}), sized "
                       f"{r.fitted_on_control:.4g} ({'ok' if r.ok_size_on_control else 'NO'}), "
                       f"VAL RMSE {r.rmse_on_control:.4g} {unit}"
                       + (f"; {_separable(r.separable_on_control, r.twin_t_on_control)}"
                          if r.separable_on_control is not None else "")
                       + (f"; indistinguishable: {', '.join(r.tied_on_control)}"
                          if r.tied_on_control else ""))
            out.append(f"  clean control records on the control's model: added "
                       f"{', '.join(r.added_on_clean) or '—'}")
        if r.effect in BATTERY_EFFECTS:
            out.append(f"  named relative to the control (baseline; control's model): "
                       f"{_relative_cell(r)}")
        if r.note:
            out.append(f"  note: {r.note}")
    n = len(rows)
    on_top = [r for r in rows if math.isfinite(r.rmse_on_control)]
    if on_top:
        out.append(f"from the control's model: named {sum(r.ok_name_on_control for r in on_top)}"
                   f"/{len(on_top)} (+ {sum(r.twin_ok_on_control for r in on_top)} twin where "
                   f"inseparable), sized within {100 * SIZE_TOLERANCE:.0f} % "
                   f"{sum(r.ok_size_on_control for r in on_top)}/{len(on_top)}")
    out.append(f"named {sum(r.ok_name for r in rows)}/{n} (+ {sum(r.twin_ok for r in rows)} twin "
               f"where inseparable; {sum(r.both_ok for r in rows)} both: named in both runs "
               f"and sized against the control, not counted; ctrl: named in both runs, size off; "
               f"NO: not named), sized within {100 * SIZE_TOLERANCE:.0f} % "
               f"{sum(r.ok_size for r in rows)}/{n}")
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
    ok_name = "auxiliary_load" in named and "auxiliary_load" not in r_ctrl.final.effects
    ok_size = abs(fitted - power_w) <= SIZE_TOLERANCE * abs(power_w)
    return BlindRow(case=case, effect="auxiliary_load", injected=power_w, fitted=fitted,
                    named_control=tuple(r_ctrl.final.effects), named_injected=named,
                    ok_name=ok_name, ok_size=ok_size,
                    both_ok=not ok_name and both_sized(
                        named_in_both("auxiliary_load", named, r_ctrl.final.effects, None),
                        power_w, fitted, 0.0),
                    rmse_control=rmse_ctrl, rmse_baseline=float(r_inj.baseline_stats.rmse),
                    rmse_final=rmse_inj)


def _found(row: BlindRow, on_control: bool) -> bool:
    """Named exactly, or as the twin where the records cannot separate the two (``both`` is
    not: see ``BlindRow.both_ok``)."""
    return (row.ok_name_on_control or row.twin_ok_on_control if on_control
            else row.ok_name or row.twin_ok)


def _smallest(tried: Sequence[BlindRow], named: Callable[[BlindRow], bool]) -> str:
    """The smallest size tried above which every size tried was named, or "none up to" the
    largest size tried (``tried`` from the smallest to the largest fault)."""
    smallest = None
    for r in reversed(tried):
        if not named(r):
            break
        smallest = r.injected
    return f"none up to {tried[-1].injected:g}" if smallest is None else f"{smallest:g}"


def _found_relative(row: BlindRow, on_control: bool) -> bool:
    """Named relative to the control, exactly or as the twin where inseparable."""
    return relative_mark(row, on_control) in ("exact", "twin")


def next_sweep_size(effect: str, ladder: Sequence[float], tried: Sequence[BlindRow]
                    ) -> float | None:
    """The detection sweep's next size of ``effect``: the first of ``ladder`` (sizes from the
    smallest to the largest fault, the last one the ceiling) larger than every size ``tried``,
    or None when the largest tried is already named in all four ways (``named_every_way``)
    or the ladder ends."""
    def fault(size: float) -> float:
        return abs(size - NEUTRAL[effect])

    largest = max(tried, key=lambda r: fault(r.injected))
    if named_every_way(largest):
        return None
    return next((s for s in ladder if fault(s) > fault(largest.injected)), None)


def named_every_way(row: BlindRow) -> bool:
    """Named (exactly or as the inseparable twin) from the baseline and on the control's
    model, each greedy and relative to the control: the sizes of ``format_detection``."""
    return all(found(row, on_control) for found in (_found, _found_relative)
               for on_control in (False, True))


def format_detection(rows: Sequence[BlindRow]) -> str:
    """Per temperature (the case label's first word) and injection: the sizes tried on one
    record set, whether the loop named each (y: exact, t: the twin where inseparable, b: in
    both runs and sized against the control, n; from the plain baseline / from the control's
    model; then the same relative to the control), and the smallest size above which every
    size tried was named (``_found``)."""
    def mark(r: BlindRow, on_control: bool) -> str:
        exact = r.ok_name_on_control if on_control else r.ok_name
        both = not on_control and r.both_ok
        return "y" if exact else "b" if both else "t" if _found(r, on_control) else "n"

    def rel(r: BlindRow, on_control: bool) -> str:
        got = relative_mark(r, on_control)
        return "y" if got == "exact" else "t" if got == "twin" else "n"

    out = []
    for temp, effect in dict.fromkeys((r.case.split()[0], r.effect) for r in rows):
        tried = sorted((r for r in rows if r.effect == effect and r.case.split()[0] == temp),
                       key=lambda r: abs(r.injected - NEUTRAL.get(effect, 0.0)))
        marks = ", ".join(f"{r.injected:g} ({mark(r, False)}/{mark(r, True)}; "
                          f"{rel(r, False)}/{rel(r, True)})" for r in tried)
        out.append(f"- {temp} {effect}: {marks} → smallest named from the baseline: "
                   f"{_smallest(tried, lambda r: _found(r, False))}, from the control's model: "
                   f"{_smallest(tried, lambda r: _found(r, True))}; relative to the control: "
                   f"{_smallest(tried, lambda r: _found_relative(r, False))} / "
                   f"{_smallest(tried, lambda r: _found_relative(r, True))}")
    return "\n".join(out)


def format_counts(rows: Sequence[BlindRow]) -> str:
    """Per injection, from the plain baseline and from the control's model: the cases, named
    exactly, twin accepted where inseparable, (from the baseline) named in both runs and sized
    against the control, sized; the separability of gain and fade; and the false positives on
    the clean controls (Markdown)."""
    out = ["| injection | cases | from the baseline: exact / twin / both / sized | on the "
           "control's model: exact / twin / sized | gain vs fade separable (baseline / "
           "control model) |",
           "|---|---|---|---|---|"]
    for effect in dict.fromkeys(r.effect for r in rows):
        these = [r for r in rows if r.effect == effect]
        sep = [r for r in these if r.separable is not None]
        seps = (f"{sum(bool(r.separable) for r in sep)}/{len(sep)} / "
                f"{sum(bool(r.separable_on_control) for r in sep)}/{len(sep)}" if sep else "")
        out.append(f"| {effect} | {len(these)} | {sum(r.ok_name for r in these)} / "
                   f"{sum(r.twin_ok for r in these)} / {sum(r.both_ok for r in these)} / "
                   f"{sum(r.ok_size for r in these)} | "
                   f"{sum(r.ok_name_on_control for r in these)} / "
                   f"{sum(r.twin_ok_on_control for r in these)} / "
                   f"{sum(r.ok_size_on_control for r in these)} | {seps} |")
    out.append("")
    out.append(false_positives(rows))
    return "\n".join(out)


def false_positives(rows: Sequence[BlindRow]) -> str:
    """The clean controls: from the baseline, the cases whose injected effect the control run
    named already (its name then shows nothing); on the control's model, the record sets where
    the loop added one of the injections' effects to the clean records (the harness would
    count it as found) and where it added anything (the records' own effects the control's
    ``--max-steps`` left out)."""
    ctrl = [r for r in rows
            if BATTERY_EFFECTS.get(r.effect, (r.effect,))[0] in r.named_control]
    injected_names = {name for name, _, _ in BATTERY_EFFECTS.values()}
    sets: dict[str, tuple[str, ...]] = {}
    for r in rows:
        sets.setdefault(r.case, r.added_on_clean)
    named = {k: v for k, v in sets.items() if injected_names & set(v)}
    added = {k: v for k, v in sets.items() if v}

    def listed(d: dict[str, tuple[str, ...]]) -> str:
        return (" (" + "; ".join(f"{k}: {', '.join(v)}" for k, v in d.items()) + ")"
                if d else "")

    return (f"false positives on the clean controls: on the control's model "
            f"{len(named)}/{len(sets)} record sets had an injection's effect added"
            f"{listed(named)}, {len(added)}/{len(sets)} any effect{listed(added)}; from the "
            f"baseline {len(ctrl)}/{len(rows)} cases had the injected effect named on the "
            f"control already")


def markdown_rows(rows: Sequence[BlindRow]) -> str:
    """The rows as a Markdown table (the manual's copy of the printed table)."""
    out = ["| case | injection | injected | fitted | size | named from the baseline "
           "| added on the control's model | sized there | gain vs fade (baseline; control "
           "model) | R0 i/c | VAL RMSE: control / injected baseline → final | relative to the "
           "control: baseline; control model |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def twins(r: BlindRow) -> str:
        if r.separable is None:
            return ""
        return (f"{_separable(r.separable, r.twin_t)}; "
                f"{_separable(r.separable_on_control, r.twin_t_on_control)}")

    for r in rows:
        ratio = "" if not math.isfinite(r.r0_ratio) else f"{r.r0_ratio:.3f}"
        finite = math.isfinite(r.rmse_on_control)
        on_top = (f"{', '.join(r.added_on_control) or '—'} ({_top_mark(r)})") if finite else ""
        sized = (f"{r.fitted_on_control:.4g} ({'ok' if r.ok_size_on_control else 'NO'})"
                 if finite else "")
        out.append(f"| {r.case} | {r.effect} | {r.injected:.4g} | {r.fitted:.4g} | "
                   f"{'ok' if r.ok_size else 'NO'} | {', '.join(r.named_injected) or '—'} "
                   f"({_name_mark(r)}) | {on_top} | {sized} | {twins(r)} | {ratio} | "
                   f"{r.rmse_control:.4g} / {r.rmse_baseline:.4g} → {r.rmse_final:.4g} | "
                   f"{_relative_cell(r)} |")
    return "\n".join(out)


def _relative_cell(r: BlindRow) -> str:
    """"name (mark); name (mark)" relative to the control (battery rows), else ""."""
    if r.effect not in BATTERY_EFFECTS:
        return ""
    return "; ".join(f"{(r.relative_on_control if top else r.relative) or '—'} "
                     f"({relative_mark(r, top)})" for top in (False, True))


def format_relative_counts(rows: Sequence[BlindRow]) -> str:
    """Per injection, named relative to the control (``relative_mark``): exact / twin / wrong /
    nothing from the plain baseline and from the control's model, and the clean controls
    (Markdown)."""
    out = ["| injection | cases | relative, from the baseline: exact / twin / wrong / nothing | "
           "relative, on the control's model: exact / twin / wrong / nothing |",
           "|---|---|---|---|"]
    battery = [r for r in rows if r.effect in BATTERY_EFFECTS]
    for effect in dict.fromkeys(r.effect for r in battery):
        these = [r for r in battery if r.effect == effect]
        cells = [" / ".join(str(sum(relative_mark(r, top) == m for r in these))
                            for m in RELATIVE_MARKS) for top in (False, True)]
        out.append(f"| {effect} | {len(these)} | {cells[0]} | {cells[1]} |")
    cells = [" / ".join(str(sum(relative_mark(r, top) == m for r in battery))
                        for m in RELATIVE_MARKS) for top in (False, True)]
    out.append(f"| all | {len(battery)} | {cells[0]} | {cells[1]} |")
    return "\n".join(out)
