"""Report ``performance``: ``powerctl bench`` on this machine — the control step against the
cantools decode floor, the EKF against filterpy, the ECM against PyBaMM, replay and simulation
throughput, loop lateness, resim, the zenoh interface against python-can's udp_multicast, and the
start-up — as the bench prints it, with the budgets and a figure of the ratios."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim_harness.report.context import ReportContext

CONFIG = Path(__file__).resolve().parents[2] / "config" / "et17.toml"
#: The report runs every section on the bench's quick plan (fewer repeats, one simulator run,
#: the first 5 min of the replay log: minutes, not the long plan's half hour on two shared
#: cores); ``powerctl bench`` without --quick runs the long plan.
BENCH_QUICK_PLAN = True
#: --quick: the two model sections only (seconds)
QUICK_SECTIONS = ("ekf", "thermal")


def performance_section(ctx: ReportContext) -> None:
    """Run the suite (every section on the bench's quick plan; --quick: two sections); table
    and plots."""
    from sim_harness.bench.stats import median_of
    from sim_harness.bench.suite import SECTIONS, run_suite, table_lines
    from sim_harness.progress import note

    skip = tuple(s for s in SECTIONS if s not in QUICK_SECTIONS) if ctx.quick else ()
    result = run_suite(str(CONFIG), quick=BENCH_QUICK_PLAN or ctx.quick,
                       work_dir=ctx.scratch / "bench", skip=skip, progress=note,
                       car_python=ctx.car_python)
    trace = result["sections"].get("control_step_real_trace", {}).get("trace")
    if trace:  # the recorded bus of the real-trace scenario (a shared reference, not data)
        from sim_harness.bench.loop_body import AR23_TRACE
        from sim_harness.datasets.registry import sha256_of

        ctx.datasets[str(Path(*AR23_TRACE.parts[2:]))] = sha256_of(trace)
    ctx.text(
        "Every figure is the median, p99 and max over repeated runs, timed on this machine while"
        " it was shared (the load average at each section's start is listed); they are reported,"
        " never asserted (`tests/test_perf_budgets.py` holds the loose regression bounds)."
        " Command: `powerctl bench" + (" --quick" if BENCH_QUICK_PLAN or ctx.quick else "")
        + (" --car-python PY" if ctx.car_python else "")
        + " --json OUT` (the bench's short plan: fewer repeats, one simulator run, the first"
        " 5 min of the replay log; without `--quick` it runs the long plan). `make bench`"
        " compiles the hot path first, as `make report` does; the build timed here is named"
        " under *Machine*."
        + (" The start-up is measured in PY, a car-like install (`pip install .`, core"
           " dependencies only: `make report` makes `.venv-car`)." if ctx.car_python else ""))
    if skip:
        ctx.text("Sections run: " + ", ".join(QUICK_SECTIONS) + ".")
    ctx.code("\n".join(table_lines(result, provenance=False)))
    ctx.heading("Budgets")
    ctx.table(["figure", "budget", "median", "met"], align="lrrl", rows=
              [[name, f"{'≤' if b['sense'] == 'max' else '≥'} {b['budget']:g}", b["median"],
                {True: "yes", False: "NO", None: "not measured"}[b["met"]]]
               for name, b in result["budgets"].items()])
    ctx.heading("Figures")
    ratios = {label: median_of(result.get(key)) for key, label in (
        ("step_over_floor", "control step / cantools decode"),
        ("ekf_over_filterpy", "EKF step / filterpy"),
        ("ecm_over_pybamm", "ECM / PyBaMM Thevenin"))}
    _ratio_plot(ctx, {k: v for k, v in ratios.items() if v is not None})
    stages = result.get("stages_us") or {}
    if stages:
        _stage_plot(ctx, {k: median_of(v) for k, v in stages.items()})


def _ratio_plot(ctx: ReportContext, ratios: dict[str, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not ratios:
        ctx.text("No ratio against a reference library was measured in this run.")
        return
    fig, ax = plt.subplots(figsize=(6.4, 2.8))
    ax.barh(list(ratios), list(ratios.values()), color="tab:blue")
    ax.axvline(1.0, color="k", lw=0.8, ls="--")
    for y, v in enumerate(ratios.values()):
        ax.annotate(f"{v:.2f}×", (v, y), xytext=(3, 0), textcoords="offset points",
                    va="center", fontsize=8)
    ax.set_xlabel("ours / reference library (median over runs; < 1: ours faster)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    ctx.figure(fig, "ratios.png", "time per operation against the reference libraries")


def _stage_plot(ctx: ReportContext, stages: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = {k: v for k, v in stages.items() if v is not None}
    fig, ax = plt.subplots(figsize=(6.4, 3.0))
    ax.barh(list(shown), list(shown.values()), color="tab:orange")
    ax.invert_yaxis()
    ax.set_xlabel("median time per control step [µs]")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    ctx.figure(fig, "control_step_stages.png", "the control step's stages (median per tick)")
