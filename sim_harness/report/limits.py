"""Report ``limits``: ``validate limits`` of the shipped default cell file on the declared split's
scoring records (never those its model was fitted or chosen on, nor those its voltage margin was
calibrated on): horizon errors, optimistic windows, margin coverage against the nominal, and the
plots of ``validate limits --plots``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim_harness.report.context import FIGURE_DPI, ReportContext
from sim_harness.report.data import registry_of

REPO = Path(__file__).resolve().parents[2]
PARAMS = REPO / "config" / "cells" / "panasonic_18650pf_diagnosed.json"
CONFIG = REPO / "config" / "et17.toml"
#: The declared split: its ``score`` records are the report's (the margin is calibrated on its
#: ``fit`` records, the model's effects chosen on its ``choose`` records).
SPLIT = REPO / "config" / "splits" / "panasonic_18650pf.toml"
#: windows start every 1 s on the 0.1 s records (--quick: every 5 s, one record)
TICK_STRIDE = 10
QUICK_TICK_STRIDE = 50


def limits_section(ctx: ReportContext) -> None:
    """Score the limits on the scoring cycles at every held ambient; tables and plots."""
    from controller.config.loader import load_settings
    from sim_harness.datasets.split import load_split, resolve
    from sim_harness.validate.limits import LimitsOptions
    from sim_harness.validate.limits_files import record_windows_of, score_tables
    from sim_harness.validate.limits_plots import limits_plots

    registry = registry_of(ctx)
    entries = list(resolve(load_split(SPLIT), registry).records["score"])
    stride = TICK_STRIDE
    if ctx.quick:
        entries = [next(e for e in entries if e.ambient_c == 25.0)]
        stride = QUICK_TICK_STRIDE
    files = [registry.path_of(e) for e in entries]
    for f in files:
        ctx.dataset(f, registry)
    settings = load_settings(CONFIG)
    k = settings.limits.soc_sigma_k
    horizons = [float(h) for h in settings.limits.horizons_s]
    options = LimitsOptions(tick_stride=stride)
    records = record_windows_of(PARAMS, CONFIG, files, options, registry.root, ctx.jobs)
    rows, summary = score_tables(records, horizons, k, options.low_soc)
    ctx.text(
        f"`config/cells/{PARAMS.name}` as a 1s1p pack with the `[limits]` and `[ekf]` settings of"
        f" `config/{CONFIG.name}` (horizons {', '.join(f'{h:g}' for h in horizons)} s, k = {k:g});"
        " the estimator starts 20 SoC points off and again mid-record. At every"
        f" {stride}-th estimator tick and each horizon: (a) the model stepped open loop under the"
        " measured current, against the measured voltage at the horizon's end (RMSE, p99, p99"
        " below SoC 0.2, optimistic windows: the measured minimum below the prediction minus the"
        " margin; coverage: measured ≥ predicted − margin); (b) the limit solver's"
        " constant-current prediction on windows whose current stays within ±10 % of its mean."
        f" The records are the scoring drive cycles of `config/splits/{SPLIT.name}` (per"
        " ambient: " + "; ".join(f"{a.temperature_c:g} °C {', '.join(a.score)}"
                                 for a in load_split(SPLIT).ambient) + "),"
        " never the cycles the model was fitted or chosen on, nor those the margin was"
        " calibrated on."
        " Command: `powerctl validate limits --params"
        f" config/cells/{PARAMS.name} --data FILE... --tick-stride {stride} --json OUT --plots"
        " DIR`.")
    nominal = summary[0]["horizons"][f"{horizons[0]:g}"]["nominal_coverage_pct"] if summary \
        else None
    ctx.heading(f"Pooled per temperature (nominal coverage {nominal:.1f} %)" if nominal else
                "Pooled per temperature")
    ctx.table(["T °C", "files", *_HEADER],
              [[s["temperature_c"], s["n_files"], *_row(h, sc)] for s in summary
               for h, sc in s["horizons"].items()])
    ctx.heading("Per file")
    ctx.table(["file", "T °C", *_HEADER],
              [[Path(r["file"]).stem.split(" ", 1)[-1].removesuffix("_Pan18650PF"),
                r["temperature_c"], *_row(h, sc)] for r in rows
               for h, sc in r["horizons"].items()])
    ctx.heading("Figures")
    for path in limits_plots(records, summary, ctx.figures, dpi=FIGURE_DPI):
        name = Path(path).name
        ctx.add_figure(name, {
            "error_vs_soc.png": "p99 of the horizon error and the median margin against SoC, per"
                                " horizon and temperature",
            "coverage.png": "coverage per temperature and horizon against the nominal",
        }.get(name, name))


_HEADER = ["H s", "RMSE mV", "p99 mV", "SoC < 0.2 p99 mV", "optimistic %", "coverage %",
           "windows", "(b) windows", "(b) coverage %", "(b) optimistic %"]


def _row(horizon: str, s: dict[str, Any]) -> list[Any]:
    """The columns of :data:`_HEADER` for one horizon's scores."""
    cc = s["constant_current"]
    return [horizon, s["rmse_mv"], s["p99_abs_mv"], s["low_soc_p99_abs_mv"],
            s["optimistic_window_pct"], s["coverage_pct"], s["n_windows"], cc["n_windows"],
            cc["coverage_pct"], cc.get("optimistic_window_pct")]
