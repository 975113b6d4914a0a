"""The whole benchmark suite: every section, the machine and versions, budgets, and a text table.

Each section records the load average before and after it (the machine is shared: a figure taken at
load 6 on 2 cores is not one taken on an idle car computer). Budgets are evaluated and
printed, never asserted here; ``tests/test_perf_budgets.py`` holds the regression bounds.
"""

from __future__ import annotations

import datetime as _dt
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim_harness.bench.machine import git_state, load_average, machine, versions
from sim_harness.bench.stats import median_of

SECTIONS = ("control_step", "control_step_real_trace", "limits", "ekf", "end_of_discharge",
            "thermal", "ecm", "closed_loop", "replay", "lateness", "resim", "zenoh", "startup")


@dataclass(frozen=True)
class Plan:
    """How much of each section to run."""

    control_step_s: float
    control_step_runs: int
    limits_s: float
    limits_runs: int
    ekf_steps: int
    ekf_runs: int
    thermal_samples: int
    thermal_runs: int
    ecm_runs: int
    sim_runs: int
    replay_log_s: float
    replay_runs: int
    lateness_s: float
    resim_logs: int
    resim_log_s: float
    resim_runs: int
    startup_runs: int
    zenoh_pings: int = 1000
    zenoh_flood_s: float = 10.0


FULL = Plan(control_step_s=60.0, control_step_runs=5, limits_s=60.0, limits_runs=3,
            ekf_steps=10000, ekf_runs=5, thermal_samples=1000, thermal_runs=5, ecm_runs=5,
            sim_runs=3, replay_log_s=1800.0, replay_runs=3, lateness_s=60.0, resim_logs=8,
            resim_log_s=300.0, resim_runs=3, startup_runs=10)
QUICK = Plan(control_step_s=20.0, control_step_runs=3, limits_s=20.0, limits_runs=2,
             ekf_steps=3000, ekf_runs=3, thermal_samples=300, thermal_runs=3, ecm_runs=2,
             sim_runs=1, replay_log_s=300.0, replay_runs=1, lateness_s=5.0, resim_logs=4,
             resim_log_s=60.0, resim_runs=1, zenoh_pings=1000, zenoh_flood_s=3.0,
             startup_runs=3)

#: (figure, budget, sense): "max" = the median must not exceed the budget, "min" = not fall below.
BUDGETS: tuple[tuple[str, float, str], ...] = (
    ("control_step_us", 60.0, "max"),
    ("step_over_floor", 2.5, "max"),
    ("limits_compute_us", 20.0, "max"),
    ("ekf_over_filterpy", 1.0, "max"),
    ("replay_x_realtime", 200.0, "min"),
    ("sim_x_realtime", 100.0, "min"),
    ("first_frame_s", 0.5, "max"),
)


def _section(result: dict[str, Any], name: str, fn: Callable[[], dict[str, Any]],
             progress: Callable[[str], None]) -> dict[str, Any]:
    progress(f"bench: {name} ...")
    load0 = load_average()
    t0 = time.perf_counter()
    out = fn()
    out["wall_s"] = round(time.perf_counter() - t0, 3)
    out["load_average_start"] = load0
    out["load_average_end"] = load_average()
    result["sections"][name] = out
    progress(f"bench: {name} done in {out['wall_s']:.1f} s (load {load0} -> "
             f"{out['load_average_end']})")
    return out


Measure = Callable[[], dict[str, Any]]


@dataclass
class _SuiteRun:
    """What the sections of one suite run share: the inputs, and what earlier sections leave for
    later ones (extra versions; the closed-loop log the replay reads)."""

    config: str
    plan: Plan
    quick: bool
    work: Path
    bench_python: str | None
    car_python: str | None
    progress: Callable[[str], None]
    extra_versions: dict[str, str | None] = field(default_factory=dict)
    log_path: Path | None = None
    log_source: str = "synthetic"


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def _control_step(run: _SuiteRun) -> Measure:
    from sim_harness.bench import loop_body

    return lambda: loop_body.bench_control_step(run.config, run.plan.control_step_s,
                                                run.plan.control_step_runs)


def _control_step_real_trace(run: _SuiteRun) -> Measure:
    from sim_harness.bench import loop_body

    return lambda: loop_body.bench_control_step_real_trace(
        _repo_root(), run.plan.control_step_runs, 30.0 if run.quick else None)


def _limits(run: _SuiteRun) -> Measure:
    from sim_harness.bench import models

    return lambda: models.bench_limits(run.config, run.plan.limits_runs, run.plan.limits_s)


def _ekf(run: _SuiteRun) -> Measure:
    from sim_harness.bench import models

    return lambda: models.bench_ekf(run.config, run.plan.ekf_runs, run.plan.ekf_steps)


def _end_of_discharge(run: _SuiteRun) -> Measure:
    from sim_harness.bench.end_of_discharge import bench_end_of_discharge

    return lambda: bench_end_of_discharge(run.config, run.plan.ekf_runs, run.plan.ekf_steps,
                                          run.plan.control_step_s)


def _thermal(run: _SuiteRun) -> Measure:
    from sim_harness.bench import models

    return lambda: models.bench_thermal(run.plan.thermal_runs, run.plan.thermal_samples)


def _ecm(run: _SuiteRun) -> Measure:
    """Our ECM against PyBaMM's; PyBaMM's versions go into the record's versions."""
    from sim_harness.bench import ecm_pybamm

    def ecm() -> dict[str, Any]:
        from controller.config.loader import load_settings

        settings = load_settings(run.config)
        cell = settings.resolve(settings.battery.cell_params)
        fig, reason = ecm_pybamm.run_ecm_vs_pybamm(cell, run.plan.ecm_runs,
                                                   bench_python=run.bench_python)
        if fig is None:
            return {"ecm_over_pybamm": None, "ecm_over_pybamm_reason": reason}
        _note_pybamm_versions(run, fig)
        return fig

    return ecm


def _note_pybamm_versions(run: _SuiteRun, out: dict[str, Any]) -> None:
    if isinstance(out.get("pybamm"), str):
        run.extra_versions["pybamm"] = f"{out['pybamm']} (in {out.get('python')})"
        for pkg in ("casadi", "pybammsolvers"):
            ver = (out.get("bench_venv_versions") or {}).get(pkg)
            if ver:
                run.extra_versions[pkg] = f"{ver} (benchmark venv)"


def _closed_loop(run: _SuiteRun) -> Measure:
    """The closed-loop simulator; its log becomes the replay section's input."""
    from sim_harness.bench import throughput

    def closed_loop() -> dict[str, Any]:
        out = throughput.bench_closed_loop(run.config, run.work, run.plan.sim_runs)
        if out.get("log"):
            run.log_path = Path(out["log"])
            run.log_source = "closed-loop simulator (powerctl sim endurance)"
        return out

    return closed_loop


def _replay(run: _SuiteRun) -> Measure:
    """Replay the closed-loop log, or a synthetic one when the simulator's log is missing."""
    from sim_harness.bench import throughput

    plan = run.plan

    def replay() -> dict[str, Any]:
        path, source = run.log_path, run.log_source
        if path is None:
            run.progress(f"bench: writing a {plan.replay_log_s:.0f} s synthetic log (cached)")
            path = throughput.synthetic_log(run.config, run.work, plan.replay_log_s)
            source = (f"synthetic ({plan.replay_log_s:.0f} s, sim_harness.synthetic.write_log;"
                      " the closed-loop simulator's log was not available)")
            return throughput.bench_replay(run.config, path, plan.replay_runs, source)
        # the simulator's log: all of it, or its first part in a quick run
        return throughput.bench_replay(run.config, path, plan.replay_runs, source,
                                       plan.replay_log_s if run.quick else None)

    return replay


def _lateness(run: _SuiteRun) -> Measure:
    from sim_harness.bench import lateness

    return lambda: lateness.bench_lateness(run.config, run.plan.lateness_s)


def _resim(run: _SuiteRun) -> Measure:
    from sim_harness.bench.resim import bench_resim

    return lambda: bench_resim(run.config, run.work, run.plan.resim_logs, run.plan.resim_log_s,
                               run.plan.resim_runs, progress=run.progress)


def _zenoh(run: _SuiteRun) -> Measure:
    from sim_harness import bench_zenoh

    return lambda: bench_zenoh.compare(run.plan.zenoh_pings, run.plan.zenoh_flood_s)


def _startup(run: _SuiteRun) -> Measure:
    from sim_harness.bench.startup import bench_startup

    return lambda: bench_startup(run.config, run.plan.startup_runs, run.car_python)


def _profile(run: _SuiteRun) -> Measure:
    from sim_harness.bench import profiling

    return lambda: profiling.profile_control_step(run.config, 2000 if run.quick else 6000)


#: Each section's set-up (imports, outside the timing), returning what the section times.
_MEASURES: dict[str, Callable[[_SuiteRun], Measure]] = {
    "control_step": _control_step, "control_step_real_trace": _control_step_real_trace,
    "limits": _limits, "ekf": _ekf, "end_of_discharge": _end_of_discharge, "thermal": _thermal,
    "ecm": _ecm, "closed_loop": _closed_loop, "replay": _replay, "lateness": _lateness,
    "resim": _resim, "zenoh": _zenoh, "startup": _startup,
}


def _new_record(config: str, quick: bool) -> dict[str, Any]:
    """The record before any section: schema, start time, config, machine, commit."""
    return {
        "schema": 1,
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "config": config,
        "quick": quick,
        "machine": {**machine(), "load_average_start": load_average()},
        "git": git_state(_repo_root()),
        "sections": {},
    }


def run_suite(config: str, quick: bool = False, work_dir: Path | None = None,
              skip: tuple[str, ...] = (), bench_python: str | None = None,
              with_profile: bool = False, car_python: str | None = None,
              progress: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Run every section not in ``skip``; return the full record (JSON-serialisable)."""
    run = _SuiteRun(config=config, plan=QUICK if quick else FULL, quick=quick,
                    work=work_dir or Path("out") / "bench", bench_python=bench_python,
                    car_python=car_python, progress=progress)
    result = _new_record(config, quick)
    for name in SECTIONS:
        if name not in skip:
            _section(result, name, _MEASURES[name](run), progress)
    if with_profile:
        _section(result, "profile", _profile(run), progress)
    result["machine"]["load_average_end"] = load_average()
    result["versions"] = versions(run.extra_versions)
    _headline(result, result["sections"])
    return result


def _headline(result: dict[str, Any], sec: dict[str, Any]) -> None:
    """The required top-level figures (None with ``<name>_reason`` when not measured)."""

    def put(name: str, section: str, key: str) -> None:
        s = sec.get(section)
        if s is None:
            result[name] = None
            result[f"{name}_reason"] = f"section '{section}' skipped"
            return
        value = s.get(key)
        result[name] = value
        if value is None:
            result[f"{name}_reason"] = s.get(f"{key}_reason", f"{section}: not measured")

    put("control_step_us", "control_step", "control_step_us")
    put("stages_us", "control_step", "stages_us")
    put("decode_floor_us", "control_step", "decode_floor_us")
    put("step_over_floor", "control_step", "step_over_floor")
    put("limits_compute_us", "limits", "compute_us")
    put("ekf_over_filterpy", "ekf", "ekf_over_filterpy")
    put("ecm_over_pybamm", "ecm", "ecm_over_pybamm")
    put("replay_x_realtime", "replay", "replay_x_realtime")
    put("sim_x_realtime", "closed_loop", "sim_x_realtime")
    put("first_frame_s", "startup", "first_frame_s")
    budgets = {}
    for name, bound, sense in BUDGETS:
        m = median_of(result.get(name))
        ok = None if m is None else (m <= bound if sense == "max" else m >= bound)
        budgets[name] = {"budget": bound, "sense": sense, "median": m, "met": ok}
    result["budgets"] = budgets


def _fmt(x: Any, digits: int = 2) -> str:
    if isinstance(x, (int, float)):
        if abs(x) >= 1000:
            return f"{x:,.0f}"
        return f"{x:.{digits}f}"
    return "—"


def _hot_path_line(hot: dict[str, Any]) -> str:
    if hot.get("compiled"):
        return (f"hot path: compiled with mypyc ({len(hot.get('compiled_modules', []))} of"
                f" {hot.get('of')} modules; make compile)")
    return "hot path: pure Python (not compiled: make compile, or POWERCTL_PURE_PYTHON was set)"


def _resim_notes(rs: dict[str, Any]) -> list[str]:
    """The resim section's figures as notes (single runs: no median / p99)."""
    if rs.get("dask_reason"):
        return [f"resim: Dask figures not measured — {rs['dask_reason']}"]
    eff = median_of(rs.get("scaling_efficiency_2"))
    notes = [f"resim: {rs['logs']} logs x {rs['log_s']:.0f} s, {rs['runs']} run(s), the config"
             f" against itself; scaling efficiency at 2 workers (median)"
             f" {_fmt(100 * eff if eff is not None else None, 1)} % (aim >= 75 %); cluster start"
             f" and worker imports {_fmt(median_of(rs['dask2'].get('cluster_start_s')))} s"
             " (2 workers, once per run); one log's job took (median, wall / CPU) "
             + ", ".join(f"{_fmt(median_of(rs[k]['job_s_per_log']))} /"
                         f" {_fmt(median_of(rs[k]['job_cpu_s_per_log']))} s {label}"
                         for k, label in (("local", "sequential"), ("dask1", "on 1 worker"),
                                          ("dask2", "on 2 workers")))
             + " (wall above CPU: the cores were not free)"]
    cm = rs.get("cost_model")
    if cm:
        cells = ", ".join(f"N={r['workers']}: {r['wall_h']:.3g} h wall ({r['core_h']:.3g}"
                          " core-h)" for r in cm["rows"])
        notes.append(f"resim cost model, {cm['archive_h']:,.0f} log-h in {cm['log_h']:g}-h logs:"
                     f" {cells}; {cm['formula']}")
    return notes


Row = tuple[str, Any, str, str]
"""(label, figure, unit, budget verdict) of one line of the benchmark table."""


def _verdict(result: dict[str, Any], name: str) -> str:
    """The budget cell of figure ``name``: bound and met / MISSED / n/a (empty without a budget)."""
    b = result.get("budgets", {}).get(name)
    if not b:
        return ""
    cmp = "≤" if b["sense"] == "max" else "≥"
    state = {True: "met", False: "MISSED", None: "n/a"}[b["met"]]
    return f"{cmp} {b['budget']:g}: {state}"


def _control_step_rows(result: dict[str, Any], sec: dict[str, Any]) -> list[Row]:
    """The control step (synthetic and real bus), its stages and the decode floor."""
    cs = sec.get("control_step", {})
    rows: list[Row] = [
        ("control step (decode+EKF+thermal+limits+encode+send)", result.get("control_step_us"),
         "µs", _verdict(result, "control_step_us")),
        ("  same, thread CPU time", cs.get("control_step_cpu_us"), "µs", ""),
    ]
    rows += [(f"  stage: {stage}", fig, "µs", "")
             for stage, fig in (cs.get("stages_us") or {}).items()]
    rows += [
        ("decode floor (cantools Message.decode, same frames)", result.get("decode_floor_us"),
         "µs", ""),
        ("step / floor (per run)", result.get("step_over_floor"), "×",
         _verdict(result, "step_over_floor")),
    ]
    rt = sec.get("control_step_real_trace", {})
    if rt.get("control_step_us"):
        rows += [
            (f"control step, real bus (AR23 trace, {rt.get('frames_per_tick', 0):.1f}"
             " frames/tick)", rt.get("control_step_us"), "µs", ""),
            (f"  decode floor (cantools, {rt.get('floor_frames_per_tick', 0):.1f} DBC"
             " frames/tick)", rt.get("decode_floor_us"), "µs", ""),
            ("  step / floor, real bus (per run)", rt.get("step_over_floor"), "×", ""),
        ]
    return rows


def _model_rows(result: dict[str, Any], sec: dict[str, Any]) -> list[Row]:
    """Limits, EKF, end of discharge, thermal and ECM figures."""
    from sim_harness.bench.end_of_discharge import table_rows as eod_rows

    lim, ekf = sec.get("limits", {}), sec.get("ekf", {})
    th, ecm = sec.get("thermal", {}), sec.get("ecm", {})
    rows: list[Row] = [
        ("limit computation (published horizon)", result.get("limits_compute_us"), "µs",
         _verdict(result, "limits_compute_us")),
        ("limit computation (all horizons + thermal predictor)",
         lim.get("compute_all_horizons_us"), "µs", ""),
        ("EKF step (ours, median per run)", ekf.get("ekf_step_us"), "µs", ""),
        ("EKF step (filterpy, median per run)", ekf.get("filterpy_step_us"), "µs", ""),
        ("EKF ours / filterpy (per run)", result.get("ekf_over_filterpy"), "×",
         _verdict(result, "ekf_over_filterpy")),
    ]
    rows += [(label, fig, unit, "")
             for label, fig, unit in eod_rows(sec.get("end_of_discharge", {}))]
    rows += [
        ("thermal step, both motors (pair, median per run)", th.get("pair_step_us"), "µs", ""),
        ("thermal predictor max current (median per run)", th.get("max_current_us"), "µs", ""),
        ("ECM 1 h @ 10 Hz, ours (per run)", ecm.get("ours_s"), "s", ""),
        ("ECM 1 h @ 10 Hz, PyBaMM Thevenin solve (per run)", ecm.get("pybamm_solve_s"), "s", ""),
        ("ECM ours / PyBaMM (per run)", result.get("ecm_over_pybamm"), "×", ""),
    ]
    return rows


def _throughput_rows(result: dict[str, Any], sec: dict[str, Any]) -> list[Row]:
    """Closed-loop simulation, replay, loop lateness and resim figures."""
    rp, la, rs = sec.get("replay", {}), sec.get("lateness", {}), sec.get("resim", {})
    rows: list[Row] = [
        ("closed-loop simulation (per run)", result.get("sim_x_realtime"), "× real time",
         _verdict(result, "sim_x_realtime")),
        ("replay end to end (read, step, write; per run)", result.get("replay_x_realtime"),
         "× real time", _verdict(result, "replay_x_realtime")),
        ("replay end to end (per run)", rp.get("replay_frames_per_s"), "frames/s", ""),
        ("replay in memory (controller + engine; per run)", rp.get("in_memory_x_realtime"),
         "× real time", ""),
        ("replay in memory (per run)", rp.get("in_memory_frames_per_s"), "frames/s", ""),
        ("loop lateness at 100 Hz (every tick)", la.get("lateness_us"), "µs", ""),
    ]
    rows += [(f"resim {label} (per run)", rs[name]["log_hours_per_wall_hour"], "log-h/wall-h", "")
             for name, label in (("local", "sequential"), ("dask1", "Dask, 1 worker"),
                                 ("dask2", "Dask, 2 workers")) if rs.get(name)]
    if rs.get("scaling_efficiency_2"):
        rows += [
            ("resim scaling efficiency, 2 workers (per run)", rs["scaling_efficiency_2"], "×",
             ""),
            ("resim engine overhead per log (Dask, per run)", rs.get("overhead_per_log_s"), "s",
             ""),
        ]
    return rows


def _startup_rows(result: dict[str, Any], sec: dict[str, Any]) -> list[Row]:
    """Start-up time to the first frame, import time and memory."""
    su = sec.get("startup", {})
    return [
        ("start-up: process start to first PowerLimits frame", result.get("first_frame_s"), "s",
         _verdict(result, "first_frame_s")),
        ("start-up: import controller.service", su.get("import_service_s"), "s", ""),
        ("start-up: peak RSS after that import", su.get("max_rss_mb"), "MB", ""),
    ]


def _header_lines(result: dict[str, Any], provenance: bool) -> list[str]:
    """Start time and commit (with ``provenance``), machine, hot path, versions, column heads."""
    m = result["machine"]
    v = result.get("versions", {})
    git = result.get("git") or {}
    provenance_lines = [
        f"powerctl bench — {result['started_utc']}{' (quick)' if result.get('quick') else ''}",
        f"code: {git.get('commit')}{' + uncommitted changes' if git.get('dirty') else ''}",
    ] if provenance else []
    return [
        *provenance_lines,
        f"machine: {m.get('cpu_model')}, {m.get('cores')} cores ({m.get('usable_cores')} usable);"
        f" load average start {m.get('load_average_start')}, end {m.get('load_average_end')}",
        _hot_path_line(m.get("hot_path") or {}),
        "versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if val is not None),
        "",
        f"{'figure':<56} {'median':>10} {'p99':>10} {'max':>10}  {'unit':<12} budget",
    ]


def _row_line(label: str, fig: Any, unit: str, budget: str) -> str:
    """One table line: median, p99 and max of a figure (dashes when it was not measured)."""
    if isinstance(fig, dict):
        return (f"{label:<56} {_fmt(fig.get('median')):>10} {_fmt(fig.get('p99')):>10}"
                f" {_fmt(fig.get('max')):>10}  {unit:<12} {budget}")
    return f"{label:<56} {'—':>10} {'—':>10} {'—':>10}  {unit:<12} {budget}"


def _measurement_notes(result: dict[str, Any], sec: dict[str, Any]) -> list[str]:
    """Why headline figures are missing, and the ECM, replay, control step and lateness details."""
    notes = [f"{key}: not measured — {result[f'{key}_reason']}"
             for key in ("ecm_over_pybamm", "sim_x_realtime", "replay_x_realtime",
                         "ekf_over_filterpy", "first_frame_s")
             if result.get(key) is None and result.get(f"{key}_reason")]
    ecm, rp = sec.get("ecm", {}), sec.get("replay", {})
    cs, la = sec.get("control_step", {}), sec.get("lateness", {})
    if ecm.get("voltage_rms_diff_mv") is not None:
        notes.append(f"ECM cross-check vs PyBaMM: voltage difference RMS"
                     f" {ecm['voltage_rms_diff_mv']:.3f} mV,"
                     f" max {ecm['voltage_max_abs_diff_mv']:.3f} mV over {ecm['samples']}"
                     " samples; PyBaMM set-up"
                     f" {ecm['pybamm_setup_s']:.2f} s (not in the ratio)")
    if rp:
        notes.append(f"replay log: {rp.get('log_source')}, {rp.get('log_duration_s', 0):.0f} s,"
                     f" {rp.get('frames_in')} frames in, {rp.get('frames_out')} out")
    if cs:
        notes.append(f"control step: {cs.get('frames_per_tick', 0):.2f} frames/tick,"
                     f" {cs.get('ticks_per_run')} ticks × {cs.get('runs')} runs; our decode"
                     f" {_fmt(cs.get('frames_decoded_per_s'), 0)} frames/s (from the median);"
                     f" send = {cs.get('send')}")
    if la:
        notes.append(_lateness_note(la))
    return notes


def _lateness_note(la: dict[str, Any]) -> str:
    """Ticks, overruns, worst lateness and the histogram of the lateness section."""
    hist = ", ".join(
        f"[{b['lo_ms']:g},{'∞' if b['hi_ms'] is None else format(b['hi_ms'], 'g')}) ms:"
        f" {b['count']}" for b in la["histogram_ms"] if b["count"])
    return (f"loop lateness over {la['wall_s']:.0f} s: {la['ticks']} ticks"
            f" (expected {la['expected_ticks']}), {la['overruns']} overruns,"
            f" {la['skipped_ticks']} skipped, worst {la['worst_lateness_ms']:.1f} ms;"
            f" histogram {hist} (reported, not asserted)")


def _section_notes(sec: dict[str, Any]) -> list[str]:
    """Resim, Zenoh and start-up notes, the load at each section's start, the p99 caveat."""
    notes: list[str] = []
    rs, zen, su = sec.get("resim", {}), sec.get("zenoh"), sec.get("startup", {})
    if rs:
        notes += _resim_notes(rs)
    if zen:
        from sim_harness.bench_zenoh import summary_lines

        notes.append("CAN over Zenoh vs raw Zenoh vs python-can udp_multicast (sim_harness."
                     "bench_zenoh):\n   " + "\n   ".join(summary_lines(zen)))
    if su:
        from sim_harness.bench.startup import notes as startup_notes

        notes += startup_notes(su)
    per_section = ", ".join(
        f"{name} {s.get('load_average_start', ['?'])[0] if s.get('load_average_start') else '?'}"
        for name, s in sec.items())
    notes.append(f"1-min load average at the start of each section: {per_section}")
    notes.append("p99 and max of per-run figures are over the runs (few runs: p99 = max)")
    return notes


def table_lines(result: dict[str, Any], provenance: bool = True) -> list[str]:
    """The benchmark table (text) with machine, load and budget verdicts (``provenance``: with
    the start time and the commit, the lines a generated report leaves out)."""
    sec = result["sections"]
    rows = (_control_step_rows(result, sec) + _model_rows(result, sec)
            + _throughput_rows(result, sec) + _startup_rows(result, sec))
    out = _header_lines(result, provenance) + [_row_line(*r) for r in rows]
    out.append("")
    out.extend(f"- {n}" for n in _measurement_notes(result, sec) + _section_notes(sec))
    prof = sec.get("profile")
    if prof:
        from sim_harness.bench.profiling import lines as profile_lines

        out.append("")
        out.extend(profile_lines(prof))
    return out
