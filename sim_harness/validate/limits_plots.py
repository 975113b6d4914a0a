"""PNG plots of ``validate limits``: horizon error against SoC per horizon, coverage per
temperature."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from controller.cli_contract import atomic_path
from controller.errors import InputError
from sim_harness.validate.limits import RecordWindows, pooled

_SOC_BINS = np.linspace(0.0, 1.0, 21)


def limits_plots(
    records: list[RecordWindows], summary: list[dict[str, Any]], folder: Path, dpi: int = 110
) -> list[str]:
    """Write ``error_vs_soc.png`` and ``coverage.png`` into ``folder``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--plots {folder}: cannot create folder ({exc.strerror})") from None
    temps = sorted({r.temperature_c for r in records}, reverse=True)
    horizons = sorted(records[0].horizons) if records else []
    fig, axes = plt.subplots(1, len(temps), figsize=(4 * len(temps), 3.6), squeeze=False,
                             sharey=True)
    centres = 0.5 * (_SOC_BINS[1:] + _SOC_BINS[:-1])
    for ax, temp in zip(axes[0], temps, strict=True):
        for h in horizons:
            w = pooled([r.horizons[h] for r in records if r.temperature_c == temp])
            idx = np.digitize(w["soc_ref"], _SOC_BINS) - 1
            p99 = [
                1e3 * float(np.quantile(np.abs(w["err_v"][idx == b]), 0.99))
                if np.count_nonzero(idx == b) >= 20 else np.nan
                for b in range(centres.size)
            ]
            margin = [
                1e3 * float(np.median(w["margin_v"][idx == b]))
                if np.count_nonzero(idx == b) >= 20 else np.nan
                for b in range(centres.size)
            ]
            line = ax.plot(centres, p99, marker="o", ms=3, label=f"|error| p99, H = {h:g} s")[0]
            ax.plot(centres, margin, ls="--", color=line.get_color(), lw=0.8,
                    label=f"margin (median), H = {h:g} s")
        ax.set_title(f"{temp:g} °C")
        ax.set_xlabel("reference SoC")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("model − measured at the horizon's end [mV]")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    p1 = folder / "error_vs_soc.png"
    with atomic_path(p1) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / max(1, len(horizons))
    x = np.arange(len(summary))
    for j, h in enumerate(horizons):
        key = f"{h:g}"
        cov = [s["horizons"][key]["coverage_pct"] or np.nan for s in summary]
        ax.bar(x + (j - (len(horizons) - 1) / 2) * width, cov, width, label=f"H = {key} s")
    if summary:
        nominal = summary[0]["horizons"][f"{horizons[0]:g}"]["nominal_coverage_pct"]
        ax.axhline(nominal, color="k", lw=0.8, ls="--", label=f"nominal {nominal:.1f} %")
    ax.set_xticks(x, [f"{s['temperature_c']:g} °C" for s in summary])
    ax.set_ylabel("coverage [%]: measured ≥ predicted − margin")
    ax.set_ylim(50, 100)
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    p2 = folder / "coverage.png"
    with atomic_path(p2) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return [str(p1), str(p2)]
