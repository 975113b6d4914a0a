"""Files of a run: ``summary.json``, ``signals.csv`` and the PNG plots (matplotlib, lazily)."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from controller.cli_contract import atomic_output, atomic_path, write_text_atomic
from controller.limits.reasons import Reason
from sim_harness.sim.run import COLUMNS


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """``summary.json`` (sorted keys, so equal runs give equal files)."""
    write_text_atomic(path, json.dumps(summary, indent=2, sort_keys=True) + "\n")


def write_signals(path: Path, rows: Sequence[tuple[float, ...]]) -> None:
    """``signals.csv``: one row per recorded tick, the columns of :data:`COLUMNS`."""
    with atomic_output(path) as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([f"{x:.6g}" for x in r])


def _reason_bands(ax: Any, t: Any, codes: Any, colours: dict[int, Any]) -> None:
    """Shade the time axis by the binding reason (one colour per reason code)."""
    start = 0
    n = len(codes)
    for i in range(1, n + 1):
        if i == n or codes[i] != codes[start]:
            code = int(codes[start])
            ax.axvspan(t[start], t[min(i, n - 1)], color=colours[code], alpha=0.25, lw=0)
            start = i


def write_plots(out_dir: Path, rows: Sequence[tuple[float, ...]]) -> list[Path]:
    """Speed, power, SoC, temperatures and limits (binding reason as bands); return the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    if not rows:
        return []
    a = np.asarray(rows, dtype=float)
    col = {name: a[:, i] for i, name in enumerate(COLUMNS)}
    t = col["t_s"]
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        p = out_dir / name
        fig.tight_layout()
        with atomic_path(p) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
        paths.append(p)

    # (file, y label, legend corner, [(series, scale, label, plot style)])
    panels: list[tuple[str, str, Any, list[tuple[str, float, str, dict[str, Any]]]]] = [
        ("speed.png", "speed [km/h]", "upper right", [
            ("target_speed_mps", 3.6, "driver target", {"lw": 0.6, "color": "0.6"}),
            ("speed_mps", 3.6, "speed", {"lw": 0.8}),
        ]),
        ("power.png", "power [kW]", "upper right", [
            ("pack_power_kw", 1.0, "battery power", {"lw": 0.6}),
            ("discharge_limit_kw", 1.0, "published discharge power limit", {"lw": 0.8}),
            ("charge_limit_kw", -1.0, "published charge power limit (−)", {"lw": 0.8}),
        ]),
        ("soc.png", "SoC [%]", "upper right", [
            ("soc_pct", 1.0, "truth SoC (pack mean)", {}),
            ("group_soc_min_pct", 1.0, "truth SoC (weakest group)", {"lw": 0.8}),
            ("ekf_soc_pct", 1.0, "controller EKF SoC", {"lw": 0.8, "ls": "--"}),
        ]),
        ("temperatures.png", "temperature [°C]", "upper left", [
            ("winding_rl_c", 1.0, "winding RL (truth)", {}),
            ("winding_rr_c", 1.0, "winding RR (truth)", {}),
            ("est_winding_rl_c", 1.0, "hottest node RL (controller)", {"ls": "--"}),
            ("cell_temp_max_c", 1.0, "hottest cell group (truth)", {}),
            ("coolant_c", 1.0, "coolant", {}),
        ]),
    ]
    for name, ylabel, corner, series in panels:
        fig, ax = plt.subplots(figsize=(11, 4))
        for key, scale, label, style in series:
            ax.plot(t, col[key] * scale, label=label, **style)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(ylabel)
        ax.legend(loc=corner)
        save(fig, name)

    codes = col["reason"].astype(int)
    used = sorted(set(codes.tolist()))
    cmap = plt.get_cmap("tab10")
    colours = {c: cmap(i % 10) for i, c in enumerate(used)}
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    _reason_bands(ax1, t, codes, colours)
    ax1.plot(t, col["discharge_limit_a"], lw=0.8, color="k", label="discharge limit")
    ax1.plot(t, col["pack_current_a"], lw=0.5, color="C0", label="pack current")
    ax1.plot(t, -col["charge_limit_a"], lw=0.8, color="C3", label="charge limit (−)")
    ax1.set_ylabel("pack current [A]")
    handles = [Patch(color=colours[c], alpha=0.4, label=Reason(c).name) for c in used]
    leg = ax1.legend(loc="upper right", fontsize=7)
    ax1.add_artist(leg)
    ax1.legend(handles=handles, loc="lower left", fontsize=7, title="binding (discharge)")
    mcodes = col["motor_reason_rl"].astype(int)
    mused = sorted(set(mcodes.tolist()))
    mcol = {c: cmap((i + 5) % 10) for i, c in enumerate(mused)}
    _reason_bands(ax2, t, mcodes, mcol)
    ax2.plot(t, col["motor_limit_rl_a"], lw=0.8, color="k", label="motor limit RL [A rms]")
    ax2.plot(t, col["i_rms_rl_a"], lw=0.5, color="C1", label="motor current RL [A rms]")
    ax2.set_ylabel("motor current [A rms]")
    ax2.set_xlabel("time [s]")
    leg2 = ax2.legend(loc="upper right", fontsize=7)
    ax2.add_artist(leg2)
    ax2.legend(handles=[Patch(color=mcol[c], alpha=0.4, label=Reason(c).name) for c in mused],
               loc="lower left", fontsize=7, title="binding (motor RL)")
    save(fig, "limits.png")
    return paths
