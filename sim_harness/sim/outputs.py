"""Files of a run: ``summary.json``, ``signals.csv`` and the PNG plots (matplotlib, lazily)."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from controller.cli_contract import atomic_output, atomic_path, write_text_atomic
from controller.limits.reasons import Reason
from sim_harness.sim.limited import LimitedSpan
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


TIME_LABEL = "time [s]  (dotted: lap crossings; hatched: standstills outside the race window)"


def lap_marks(t: Any, lap: Any) -> list[tuple[float, int]]:
    """(time [s], laps completed) at each sample where the lap count goes up."""
    import numpy as np

    k = np.flatnonzero(np.diff(lap) > 0) + 1
    return [(float(t[i]), int(lap[i])) for i in k]


def stop_spans(t: Any, speed_mps: Any) -> list[tuple[float, float]]:
    """(start, end) [s] of the standstills the race window leaves out (start hold, driver
    change: ``sim_harness.race_window.long_stops``)."""
    import numpy as np

    from sim_harness.race_window import long_stops

    stopped = long_stops(t, speed_mps)
    d = np.diff(np.concatenate(([0], stopped.astype(np.int8), [0])))
    return [(float(t[s]), float(t[min(e, t.size - 1)]))
            for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True)]


def draw_laps(ax: Any, marks: list[tuple[float, int]], label_top: bool,
              stops: Sequence[tuple[float, float]] = ()) -> None:
    """Dotted vertical lines at the lap crossings (lap numbers above the axes when
    ``label_top``) and the long standstills hatched and named."""
    for a, b in stops:
        ax.axvspan(a, b, facecolor="none", edgecolor="0.8", hatch="//", lw=0, zorder=0)
        if label_top and b - a > 30.0:
            ax.annotate(f"stop {b - a:.0f} s", (0.5 * (a + b), 1.0),
                        xycoords=("data", "axes fraction"), xytext=(0, 2),
                        textcoords="offset points", fontsize=6, color="0.3", ha="center",
                        va="bottom")
    for x, n in marks:
        ax.axvline(x, color="0.6", lw=0.5, ls=":", zorder=0)
        if label_top and (n % 5 == 0 or n == 1):
            ax.annotate(f"lap {n}", (x, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(0, 2), textcoords="offset points", fontsize=6, color="0.4",
                        ha="center", va="bottom")


def shade_causes(ax: Any, spans: Sequence[LimitedSpan], causes: Sequence[str],
                 colours: dict[str, Any]) -> dict[str, float]:
    """Draw each span as a bar in its cause's row (row i = ``causes[i]``); return the drawn time
    per cause [s], read back from the rectangles (equal to ``time_limited_s`` by construction).
    A hairline edge keeps spans shorter than a pixel visible; it adds no time."""
    import numpy as np

    by_cause: dict[str, list[tuple[float, float]]] = {c: [] for c in causes}
    for sp in spans:
        by_cause[sp.cause].append((sp.start_s, sp.duration_s))
    drawn: dict[str, float] = {}
    for row, cause in enumerate(causes):
        bars = ax.broken_barh(by_cause[cause], (row - 0.4, 0.8), facecolors=colours[cause],
                              edgecolors=colours[cause], linewidth=0.4)
        drawn[cause] = float(sum(np.ptp(path.vertices[:, 0]) for path in bars.get_paths()))
    return drawn


def write_plots(out_dir: Path, rows: Sequence[tuple[float, ...]],
                limited: Sequence[LimitedSpan] = (), offset_note: str = "") -> list[Path]:
    """Speed, power, SoC, temperatures and limits; return the paths. ``limited``: the spans the
    summary's ``time_limited_s`` sums (shaded in limits.png); ``offset_note``: why the
    controller's winding estimate differs from the truth (written on temperatures.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if not rows:
        return []
    a = np.asarray(rows, dtype=float)
    col = {name: a[:, i] for i, name in enumerate(COLUMNS)}
    t = col["t_s"]
    marks = lap_marks(t, col["lap"])
    stops = stop_spans(t, col["speed_mps"])
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        p = out_dir / name
        with atomic_path(p) as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)

    def outside_legend(ax: Any, **kw: Any) -> Any:
        # right of the axes: a legend never covers data
        return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
                         borderaxespad=0.0, **kw)

    # (file, y label, [(series, scale, label, plot style)])
    panels: list[tuple[str, str, list[tuple[str, float, str, dict[str, Any]]]]] = [
        ("speed.png", "speed [km/h]", [
            ("target_speed_mps", 3.6, "driver target", {"lw": 0.6, "color": "0.6"}),
            ("speed_mps", 3.6, "speed", {"lw": 0.8}),
        ]),
        ("power.png", "power [kW]", [
            ("pack_power_kw", 1.0, "battery power", {"lw": 0.6}),
            ("discharge_limit_kw", 1.0, "published discharge power limit", {"lw": 0.9}),
            ("charge_limit_kw", -1.0, "published charge power limit (−)", {"lw": 0.9}),
        ]),
        ("soc.png", "SoC [%]", [
            ("soc_pct", 1.0, "truth SoC (pack mean)", {}),
            ("group_soc_min_pct", 1.0, "truth SoC (weakest group)", {"lw": 0.8}),
            ("ekf_soc_pct", 1.0, "controller EKF SoC", {"lw": 0.8, "ls": "--"}),
        ]),
    ]
    for name, ylabel, series in panels:
        fig, ax = plt.subplots(figsize=(12, 4))
        for key, scale, label, style in series:
            ax.plot(t, col[key] * scale, label=label, **style)
        draw_laps(ax, marks, True, stops)
        ax.set_xlabel(TIME_LABEL)
        ax.set_ylabel(ylabel)
        outside_legend(ax)
        save(fig, name)

    save(_temperatures(plt, t, col, marks, stops, offset_note, outside_legend),
         "temperatures.png")
    save(_limits(plt, t, col, marks, stops, limited, outside_legend), "limits.png")
    return paths


def _signed(x: float) -> str:
    """``+1.2`` / ``−1.2`` (a true minus sign)."""
    return f"{x:+.1f}".replace("-", "−")


def _same_note(a: Any, b: Any, unit: str) -> str:
    import numpy as np

    return f"max |RL − RR| {float(np.max(np.abs(a - b))):.2f} {unit}"


def _reason_times(codes: Any, dt_s: float) -> str:
    """'NAME 1244 s, NAME 425 s': time each reason bound the published limit (signal rows)."""
    import numpy as np

    values, counts = np.unique(codes.astype(int), return_counts=True)
    order = np.argsort(-counts)
    return ", ".join(f"{Reason(int(values[i])).name} {counts[i] * dt_s:.0f} s" for i in order)


def _limits(plt: Any, t: Any, col: dict[str, Any], marks: list[tuple[float, int]],
            stops: Sequence[tuple[float, float]], limited: Sequence[LimitedSpan],
            outside_legend: Any) -> Any:
    """limits.png: a strip per cause of what cut the torque (the summary's accounting), the pack
    current with its limits, both motors' RMS currents with their limits."""
    import numpy as np

    causes = sorted({sp.cause for sp in limited})
    cmap = plt.get_cmap("tab10")
    colours = {c: cmap(i % 10) for i, c in enumerate(causes)}
    n = max(1, len(causes))
    fig, (ax0, ax1, ax2) = plt.subplots(
        3, 1, figsize=(12, 8.5), sharex=True,
        gridspec_kw={"height_ratios": [0.35 + 0.22 * n, 3, 3]})
    drawn = shade_causes(ax0, limited, causes, colours)
    ax0.set_yticks(range(len(causes)))
    ax0.set_yticklabels([f"{c}  {drawn[c]:.1f} s" for c in causes] or [], fontsize=7)
    ax0.set_ylim(-0.6, n - 0.4)
    ax0.invert_yaxis()
    ax0.set_title("what cut the car's torque, and for how long (the summary's time_limited_s)",
                  fontsize=8, loc="left", pad=12)
    if not causes:
        ax0.set_yticks([])
        ax0.text(0.5, 0.5, "nothing cut the torque", transform=ax0.transAxes, ha="center",
                 va="center", fontsize=8)
    draw_laps(ax0, marks, True, stops)
    dt_row = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    ax1.plot(t, col["discharge_limit_a"], lw=0.8, color="k",
             label="published discharge limit\n(bound by " + _reason_times(col["reason"], dt_row)
             + ")")
    ax1.plot(t, col["pack_current_a"], lw=0.5, color="C0", label="pack current")
    ax1.plot(t, -col["charge_limit_a"], lw=0.8, color="C3", label="published charge limit (−)")
    ax1.set_ylabel("pack current [A]")
    draw_laps(ax1, marks, False, stops)
    outside_legend(ax1)
    ax2.plot(t, col["motor_limit_rl_a"], color="k", lw=1.6, alpha=0.5, label="motor limit RL")
    ax2.plot(t, col["motor_limit_rr_a"], color="k", lw=0.6, ls=(0, (4, 3)),
             label="motor limit RR (" + _same_note(col["motor_limit_rl_a"],
                                                   col["motor_limit_rr_a"], "A") + ")")
    ax2.plot(t, col["i_rms_rl_a"], color="C1", lw=1.2, alpha=0.6, label="motor current RL")
    ax2.plot(t, col["i_rms_rr_a"], color="C2", lw=0.4,
             label="motor current RR (" + _same_note(col["i_rms_rl_a"], col["i_rms_rr_a"], "A")
             + ")")
    ax2.set_ylabel("motor current [A rms]")
    ax2.set_xlabel(TIME_LABEL)
    draw_laps(ax2, marks, False, stops)
    outside_legend(ax2)
    return fig


def _temperatures(plt: Any, t: Any, col: dict[str, Any], marks: list[tuple[float, int]],
                  stops: Sequence[tuple[float, float]], offset_note: str,
                  outside_legend: Any) -> Any:
    """temperatures.png: both windings (RR drawn over RL, dashed), the controller's estimates,
    cells and coolant, with the estimate–truth offset at the hottest point explained."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(12, 4.5))
    ax.plot(t, col["winding_rl_c"], color="C3", lw=2.4, alpha=0.55, label="winding RL (truth)")
    ax.plot(t, col["winding_rr_c"], color="k", lw=0.7, ls=(0, (4, 3)),
            label="winding RR (truth; " + _same_note(col["winding_rl_c"], col["winding_rr_c"],
                                                     "K") + ")")
    ax.plot(t, col["est_winding_rl_c"], color="C0", lw=1.6, alpha=0.6,
            label="hottest node RL (controller)")
    ax.plot(t, col["est_winding_rr_c"], color="C9", lw=0.7, ls=(0, (4, 3)),
            label="hottest node RR (controller)")
    ax.plot(t, col["cell_temp_max_c"], color="C1", lw=1.0, label="hottest cell group (truth)")
    ax.plot(t, col["coolant_c"], color="C4", lw=1.0, label="coolant")
    k = int(np.argmax(col["winding_rl_c"]))
    truth, est = float(col["winding_rl_c"][k]), float(col["est_winding_rl_c"][k])
    ax.annotate("", xy=(t[k], est), xytext=(t[k], truth),
                arrowprops={"arrowstyle": "<->", "color": "0.2", "lw": 0.8})
    ax.annotate(f"controller {_signed(est - truth)} K", (t[k], est), xytext=(-6, -12),
                textcoords="offset points", ha="right", va="top", fontsize=7,
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.6", "alpha": 0.9})
    caption = (f"Controller's hottest-node estimate vs truth winding at the hottest point: "
               f"{_signed(est - truth)} K ({truth:.1f} °C truth, t = {t[k]:.0f} s).")
    if offset_note:
        caption += "\n" + offset_note
    ax.text(0.0, -0.2, caption, transform=ax.transAxes, ha="left", va="top", fontsize=7.5)
    draw_laps(ax, marks, True, stops)
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("temperature [°C]")
    outside_legend(ax)
    return fig
