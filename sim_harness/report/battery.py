"""Report ``battery``: ``validate battery`` of the shipped Panasonic 18650PF parameter files on
the drive cycles at the five ambient temperatures (open loop, and the SoC EKF from a wrong start).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim_harness.report.context import ReportContext
from sim_harness.report.data import registry_of

CELLS = Path(__file__).resolve().parents[2] / "config" / "cells"
#: The shipped files: what each is (the pulse-test reference and the diagnosed default).
SHIPPED = {
    "panasonic_18650pf_2rc.json": "pulse-test reference (2RC from HPPC + C/20 only)",
    "panasonic_18650pf_diagnosed.json": "diagnosed default (the residual loop's model)",
}
#: --quick: one file at each of these temperatures, the default parameter file only.
QUICK_TEMPERATURES = (25.0, -20.0)


def battery_section(ctx: ReportContext) -> None:
    """Validate each shipped file on every held-ambient drive cycle; tables and plots."""
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.registry import validation_drive_cycles
    from sim_harness.validate.battery_files import mark_seen, summarize, validate_files
    from sim_harness.validate.runner import ValidationOptions
    from sim_harness.validate.settings import make_settings

    registry = registry_of(ctx)
    entries = validation_drive_cycles(registry)
    shipped = dict(SHIPPED)
    if ctx.quick:
        entries = [next(e for e in entries if e.ambient_c == t) for t in QUICK_TEMPERATURES]
        shipped = dict(list(SHIPPED.items())[-1:])
    files = [registry.path_of(e) for e in entries]
    for f in files:
        ctx.dataset(f, registry)
    settings = make_settings(None, {})
    options = ValidationOptions()
    ctx.text(
        "Each shipped parameter file run on every drive cycle recorded at a held ambient"
        " temperature (the cycles were never used to fit the pulse-test reference): the cell"
        " model **open loop** from the known start SoC, and the **SoC EKF** started 20 points"
        " off (+20 and −20, at the first sample and again mid-record under load). SoC errors are"
        f" counted from {options.settle_s:g} s after each EKF start; convergence is |error| < 2"
        " points from then on. The file's measurement chain (the tester's current-to-voltage"
        " skew) is applied. Command: `powerctl validate battery --params FILE --drive-cycles`.")
    results: dict[str, list[dict[str, Any]]] = {}
    for name, what in shipped.items():
        params = load_cell_parameters(CELLS / name)
        rows = validate_files(CELLS / name, files, settings, options, registry.root, ctx.jobs)
        mark_seen(rows, params.provenance)
        results[name] = rows
        ctx.heading(f"`config/cells/{name}`: {what}")
        summary = summarize(rows)
        ctx.table(
            ["T °C", "unseen files", "seen by the fit (left out)", "V RMSE mean mV", "median",
             "max", "MAE % of nominal", "SoC RMSE mean pts", "median", "convergence median s",
             "not converged"],
            [[s["temperature_c"], s["n_files"], s["n_seen_by_fit"], s["voltage_rmse_mv"]["mean"],
              s["voltage_rmse_mv"]["median"], s["voltage_rmse_mv"]["max"],
              s["voltage_mae_pct_nominal"]["mean"], s["soc_rmse_pct"]["mean"],
              s["soc_rmse_pct"]["median"], s["convergence_s"]["median"], s["n_not_converged"]]
             for s in summary])
        ctx.text(f"Per file ({params.name}; mean err = model − measured; conv ±20: mid-record"
                 " convergence from +20 / −20 points; seen: the file's provenance names it as a"
                 " record it was fitted on (fit) or chose its effects on (chose)):")
        ctx.table(
            ["file", "T °C", "V RMSE mV", "MAE mV", "max mV", "mean err mV", "SoC RMSE pts",
             "SoC max pts", "conv +20 s", "conv −20 s", "seen"],
            [[_short(r["file"]), r["temperature_c"], r["voltage_rmse_mv"],
              r["voltage_mae_mv"], r["voltage_max_mv"], r["extra"]["voltage_mean_error_mv"],
              r["soc_rmse_pct"], r["soc_max_pct"], r["convergence_s"],
              r["extra"]["ekf"].get("mid_minus", {}).get("convergence_s"),
              r["seen_as"] or "—"] for r in rows])
    ctx.heading("Figures")
    _plots(ctx, results)


def _plots(ctx: ReportContext, results: dict[str, list[dict[str, Any]]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    for key, ylabel, filename, caption in (
            ("voltage_rmse_mv", "open-loop voltage RMSE [mV]", "voltage_rmse.png",
             "open-loop voltage RMSE per drive cycle against ambient temperature"),
            ("soc_rmse_pct", "EKF SoC RMSE from a +20-point start [points]", "soc_rmse.png",
             "SoC RMSE of the EKF started 20 points high, per drive cycle")):
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        for j, (name, rows) in enumerate(results.items()):
            temps = np.array([r["temperature_c"] for r in rows], dtype=float)
            vals = np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=float)
            offset = (j - (len(results) - 1) / 2) * 1.2
            ax.plot(temps + offset, vals, "o", ms=4, alpha=0.7, label=Path(name).stem)
            medians = [(t, float(np.nanmedian(vals[temps == t]))) for t in sorted(set(temps))
                       if np.isfinite(vals[temps == t]).any()]
            if medians:
                ax.plot(*zip(*medians, strict=True), "-", lw=1, alpha=0.7)
        ax.set_xlabel("ambient temperature [°C] (points: drive cycles; lines: median)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        ctx.figure(fig, filename, caption)


def _short(file: str) -> str:
    """A Panasonic file's name without its date prefix and suffix (``25degC_Cycle_1``)."""
    return Path(file).stem.split(" ", 1)[-1].removesuffix("_Pan18650PF")
