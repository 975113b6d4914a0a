"""The aggregated outputs of a run: ``summary.json``, ``report.md`` and ``differences.png``.

Everything here is computed from the per-log results alone (no run times, no host names), so a
run gives the same bytes on every engine.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim_harness.resim.compare import WHERE_BINS
from sim_harness.resim.signals import unit_suffix

SUMMARY_FORMAT = "powerctl.resim.summary/1"
OPEN_LOOP = (
    "Re-simulation is open loop: the recorded car did not react to the changed limits. Inputs"
    " (currents, temperatures, speeds) are what the car did under the limits of the day, so a"
    " difference shows what the other set-up would have published on that drive, not how the"
    " drive would have gone under it.")
#: Logs listed per signal in the report (the rest are in summary.json and results/).
REPORT_ROWS = 20
PLOT_FILE = "differences.png"


def _bin_ticks(n: int) -> np.ndarray:
    """Ticks in each of the WHERE_BINS parts of an n-tick log (the bins of ``compare``)."""
    return np.bincount(np.arange(n, dtype=np.int64) * WHERE_BINS // max(n, 1),
                       minlength=WHERE_BINS)[:WHERE_BINS]


def _aggregate_signal(key: str, per_log: list[tuple[dict[str, Any], dict[str, Any]]]
                      ) -> dict[str, Any]:
    first = next((m for _, m in per_log if "incomparable" not in m), per_log[0][1])
    unit = first["unit"]
    kind = first.get("kind", "numeric")
    agg: dict[str, Any] = {"unit": unit, "kind": kind}
    comparable = [(r, m) for r, m in per_log if "incomparable" not in m]
    ticks = sum(r["ticks"] for r, _ in comparable)
    differ = sum(m["ticks_differ"] for _, m in comparable)
    agg.update({
        "logs_compared": len(comparable),
        "logs_differ": sum(1 for _, m in comparable if m["ticks_differ"]),
        "ticks": ticks,
        "ticks_differ": differ,
        "differ_fraction": differ / ticks if ticks else 0.0,
    })
    where = np.zeros(WHERE_BINS, dtype=np.int64)
    sizes = np.zeros(WHERE_BINS, dtype=np.int64)
    for r, m in comparable:
        where += np.asarray(m["where_ticks_differ"], dtype=np.int64)
        sizes += _bin_ticks(r["ticks"])
    agg["where_differ_fraction"] = [float(w / s) if s else 0.0
                                    for w, s in zip(where.tolist(), sizes.tolist(), strict=True)]
    if kind == "enumeration":
        pairs: dict[tuple[str, str], list[float]] = {}
        for _, m in comparable:
            for c in m["changes"]:
                acc = pairs.setdefault((c["from"], c["to"]), [0, 0.0])
                acc[0] += c["ticks"]
                acc[1] += c["time_s"]
        agg["changes"] = [{"from": f, "to": t, "ticks": int(v[0]), "time_s": round(v[1], 6)}
                          for (f, t), v in sorted(pairs.items(), key=lambda kv: (-kv[1][0], kv[0]))]
    else:
        suffix = unit_suffix(unit)
        mx, mean_abs, mean_diff = (f"{m}_{suffix}" if suffix else m
                                   for m in ("max_abs", "mean_abs", "mean_diff"))
        valued = [(r, m) for r, m in comparable if m.get(mx) is not None]
        if valued:
            worst_r, worst_m = max(valued, key=lambda rm: (rm[1][mx], rm[0]["log"]))
            agg[mx] = worst_m[mx]
            agg["max_abs_log"] = worst_r["log"] if worst_m[mx] else None
            weight = sum(m["ticks_valued"] for _, m in valued)
            agg[mean_abs] = sum(m[mean_abs] * m["ticks_valued"] for _, m in valued) / weight
            agg[mean_diff] = sum(m[mean_diff] * m["ticks_valued"] for _, m in valued) / weight
        else:
            agg.update({mx: None, "max_abs_log": None, mean_abs: None, mean_diff: None})
    incomparable = [{"log": r["log"], "reason": m["incomparable"]}
                    for r, m in per_log if "incomparable" in m]
    if incomparable:
        agg["incomparable"] = incomparable
    return agg


def summarize(results: Sequence[dict[str, Any]], header: dict[str, Any],
              gate: dict[str, Any] | None) -> dict[str, Any]:
    """``summary.json``: counts, every signal aggregated over the compared logs, the failed
    logs with their reasons and the gate's verdict. ``header`` names the set-ups and the
    controller."""
    ok = [r for r in results if r["status"] == "ok"]
    failed = [{"log": r["log"], "reason": r["reason"]} for r in results if r["status"] != "ok"]
    by_signal: dict[str, list[tuple[dict[str, Any], dict[str, Any]]]] = {}
    for r in ok:
        for key, m in r["signals"].items():
            by_signal.setdefault(key, []).append((r, m))
    return {
        "format": SUMMARY_FORMAT,
        **header,
        "open_loop": OPEN_LOOP,
        "logs": {"total": len(results), "compared": len(ok),
                 "identical": sum(1 for r in ok if r["identical"]),
                 "differ": sum(1 for r in ok if not r["identical"]), "failed": len(failed)},
        "log_time_s": round(sum(r["duration_s"] for r in ok), 6),
        "signals": {k: _aggregate_signal(k, v) for k, v in sorted(by_signal.items())},
        "failed": failed,
        "gate": gate,
    }


def _g(x: Any, digits: int = 4) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %" if x else "0"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _numeric_names(unit: str) -> tuple[str, str, str]:
    s = unit_suffix(unit)
    a, b, c = (f"{m}_{s}" if s else m for m in ("max_abs", "mean_abs", "mean_diff"))
    return a, b, c


def _identity_lines(summary: dict[str, Any]) -> list[str]:
    """Title, open-loop caveat and the run's identity table (config, baseline, controller, logs)."""
    logs = summary["logs"]
    base = summary["baseline"]
    against = (f"reference run `{base['reference']}` (its config `{base['config']}`)"
               if "reference" in base else f"`{base['config']}`")
    ctl = summary["controller"]
    return [
        f"# Re-simulation: `{summary['config']['config']}` against {against}",
        "",
        f"> {OPEN_LOOP}",
        "",
        "| | |",
        "|---|---|",
        f"| config | `{summary['config']['config']}`"
        f" (set-up {summary['config']['fingerprint'][:12]}) |",
        f"| baseline | {against} (set-up {base['fingerprint'][:12]}) |",
        f"| controller | powerctl {ctl['package']}, sources {ctl['sources_sha256'][:12]},"
        f" build {ctl['build'][:18]} |",
        f"| logs | {logs['total']}: {logs['compared']} compared ({logs['identical']} identical,"
        f" {logs['differ']} differ), {logs['failed']} failed |",
        f"| log time compared | {summary['log_time_s'] / 3600:.3g} h |",
        "",
        "Differences are config − baseline, tick by tick, in the signal's unit; a reason change"
        " reads baseline → config.",
        "",
    ]


def _signals_table(signals: dict[str, Any]) -> list[str]:
    """One row per signal: logs and ticks that differ, and for numbers the size of it."""
    lines = [
        "## Signals",
        "",
        "| signal | unit | logs that differ | ticks that differ | max abs diff | mean abs diff |"
        " mean diff | largest on |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, s in signals.items():
        if s["kind"] == "numeric":
            mx, ma, md = _numeric_names(s["unit"])
            vals = [_g(s.get(mx)), _g(s.get(ma)), _g(s.get(md)),
                    f"`{_cell(s['max_abs_log'])}`" if s.get("max_abs_log") else "—"]
        else:
            vals = ["", "", "", ""]
        lines.append(f"| {key} | {s['unit'] or '—'} | {s['logs_differ']} of {s['logs_compared']}"
                     f" | {_pct(s['differ_fraction'])} | " + " | ".join(vals) + " |")
    return lines


def _where_lines() -> list[str]:
    """The heading and caption of the plot of where in the logs the differences sit."""
    return ["", "## Where the differences sit", "",
            f"![share of ticks that differ, by position in the log]({PLOT_FILE})", "",
            "One row per signal that differs; across: the position in the log (0–100 % of its"
            f" duration, {WHERE_BINS} parts); colour: the share of ticks there that differ,"
            " over all compared logs.", ""]


def _signal_lines(key: str, s: dict[str, Any], ok: Sequence[dict[str, Any]]) -> list[str]:
    """A signal that differs: its logs, largest difference first (at most ``REPORT_ROWS``), and
    for an enumeration the changes from baseline to config."""
    lines = [f"## {key}" + (f" ({s['unit']})" if s["unit"] else ""), ""]
    rows = [(r, r["signals"][key]) for r in ok
            if r["signals"].get(key, {}).get("ticks_differ")]
    if s["kind"] == "numeric":
        mx, ma, md = _numeric_names(s["unit"])
        rows.sort(key=lambda rm: (-(rm[1].get(mx) or 0.0), rm[0]["log"]))
        lines += ["| log | ticks that differ | first at | max abs diff | mean abs diff |"
                  " mean diff |", "|---|---|---|---|---|---|"]
        lines += [f"| `{_cell(r['log'])}` | {_pct(m['differ_fraction'])} |"
                  f" {_g(m['first_differ_s'])} s | {_g(m.get(mx))} | {_g(m.get(ma))}"
                  f" | {_g(m.get(md))} |" for r, m in rows[:REPORT_ROWS]]
    else:
        rows.sort(key=lambda rm: (-rm[1]["ticks_differ"], rm[0]["log"]))
        lines += ["| log | ticks that differ | first at |", "|---|---|---|"]
        lines += [f"| `{_cell(r['log'])}` | {_pct(m['differ_fraction'])} |"
                  f" {_g(m['first_differ_s'])} s |" for r, m in rows[:REPORT_ROWS]]
    if len(rows) > REPORT_ROWS:
        lines.append(f"\n… and {len(rows) - REPORT_ROWS} more logs (summary.json, results/).")
    if s["kind"] == "enumeration":
        lines += ["", "| from (baseline) | to (config) | ticks | time |", "|---|---|---|---|"]
        lines += [f"| {c['from']} | {c['to']} | {c['ticks']} | {_g(c['time_s'])} s |"
                  for c in s["changes"]]
    lines.append("")
    return lines


def _unchanged_lines(signals: dict[str, Any]) -> list[str]:
    """The signals identical everywhere, and those that could not be compared (with why)."""
    lines: list[str] = []
    same = [k for k, s in signals.items() if not s["ticks_differ"]]
    if same:
        lines += ["## Identical on every compared log", "", ", ".join(same), ""]
    incomparable = {k: s["incomparable"] for k, s in signals.items() if s.get("incomparable")}
    if incomparable:
        lines += ["## Not compared", ""]
        lines += [f"- {key}: {entries[0]['reason']} ({len(entries)} logs)"
                  for key, entries in incomparable.items()]
        lines.append("")
    return lines


def _failed_lines(failed: Sequence[dict[str, Any]]) -> list[str]:
    """The logs that failed, with their reasons (nothing when none did)."""
    if not failed:
        return []
    return (["## Failed logs", "", "| log | reason |", "|---|---|"]
            + [f"| `{_cell(f['log'])}` | {_cell(f['reason'])} |" for f in failed] + [""])


def _gate_lines(gate: dict[str, Any] | None) -> list[str]:
    """The gate's conditions, verdict, violations and the logs it could not evaluate."""
    if gate is None:
        return []
    verdict = "passed" if gate["passed"] else "FAILED"
    lines = ["## Gate", "", f"Conditions: {', '.join(f'`{c}`' for c in gate['conditions'])}"
             f" — **{verdict}**", ""]
    if gate["violations"]:
        lines += ["| log | condition | signal | value |", "|---|---|---|---|"]
        lines += [f"| `{_cell(v['log'])}` | `{v['condition']}` | {v['signal']} |"
                  f" {_g(v['value'])} |" for v in gate["violations"]]
        lines.append("")
    if gate["unevaluated"]:
        lines.append(f"Not evaluated (the log failed): {len(gate['unevaluated'])} logs.")
        lines.append("")
    return lines


def report_lines(summary: dict[str, Any], results: Sequence[dict[str, Any]]) -> list[str]:
    """``report.md``: the run's identity, a table of all signals, the plot, a table per signal
    that differs, the failed logs and the gate."""
    signals = summary["signals"]
    ok = [r for r in results if r["status"] == "ok"]
    lines = _identity_lines(summary) + _signals_table(signals) + _where_lines()
    for key, s in signals.items():
        if s["ticks_differ"]:
            lines += _signal_lines(key, s, ok)
    return (lines + _unchanged_lines(signals) + _failed_lines(summary["failed"])
            + _gate_lines(summary.get("gate")))


def plot_differences(summary: dict[str, Any], path: Path) -> None:
    """``differences.png``: share of ticks that differ by signal and position in the log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    signals = summary["signals"]
    keys = [k for k, s in signals.items() if s["ticks_differ"]]
    grid = np.array([signals[k]["where_differ_fraction"] for k in keys]) if keys else np.zeros(
        (1, WHERE_BINS))
    fig, ax = plt.subplots(figsize=(9.0, 1.6 + 0.32 * max(len(keys), 1)))
    try:
        im = ax.imshow(grid, aspect="auto", interpolation="nearest", cmap="viridis", vmin=0.0,
                       vmax=max(float(grid.max()), 1e-9), extent=(0.0, 100.0, len(grid), 0))
        ax.set_yticks(np.arange(len(grid)) + 0.5, keys or ["(no signal differs)"], fontsize=8)
        ax.set_xlabel("position in the log [% of its duration]")
        n = summary["logs"]["compared"]
        ax.set_title(f"Where the published signals differ ({n} log{'s' if n != 1 else ''},"
                     " config against baseline)", fontsize=10)
        fig.colorbar(im, ax=ax, label="share of ticks that differ")
        fig.tight_layout()
        fig.savefig(path, dpi=110, metadata={"Software": None})
    finally:
        plt.close(fig)
