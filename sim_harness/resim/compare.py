"""Tick-by-tick comparison of two runs' published signals (config side against the baseline).

Per signal: the ticks whose published values differ (a value against "not yet sent" counts),
their share, the log time of the first one; for numeric signals the largest and mean absolute
difference and the mean signed difference (config − baseline) over the ticks where both sides had
a value (``ticks_valued``), in the signal's unit; for enumerations (reasons, status) the from→to
table (baseline value → config value: ticks and time). ``where`` counts the differing ticks in
:data:`WHERE_BINS` equal parts of the log, for the report's plot.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controller.errors import DataError
from sim_harness.resim.outputs import RunOutputs
from sim_harness.resim.signals import unit_suffix

#: Parts of a log the differing ticks are counted in (``where``).
WHERE_BINS = 50
#: The value name of a tick before the signal was first sent.
NOT_SENT = "(not sent)"


def _name(code: float, choices: dict[str, str] | None) -> str:
    if code != code:
        return NOT_SENT
    raw = str(int(code)) if float(code).is_integer() else repr(float(code))
    return (choices or {}).get(raw, raw)


def compare_signal(config: np.ndarray, baseline: np.ndarray, period_s: float, unit: str,
                   choices: dict[str, str] | None) -> dict[str, Any]:
    """The metrics of one signal (see the module docstring)."""
    n = len(config)
    differ = (config != baseline) & ~(np.isnan(config) & np.isnan(baseline))
    idx = np.flatnonzero(differ)
    out: dict[str, Any] = {
        "unit": unit,
        "kind": "enumeration" if choices else "numeric",
        "ticks_differ": len(idx),
        "differ_fraction": float(len(idx) / n) if n else 0.0,
        "first_differ_s": round(float(idx[0]) * period_s, 6) if len(idx) else None,
    }
    if choices:
        pairs: dict[tuple[str, str], int] = {}
        if len(idx):
            both = np.stack([baseline[idx], config[idx]], axis=1)
            uniq, counts = np.unique(both, axis=0, return_counts=True)
            for (b, c), count in zip(uniq.tolist(), counts.tolist(), strict=True):
                key = (_name(b, choices), _name(c, choices))
                pairs[key] = pairs.get(key, 0) + int(count)
        out["changes"] = [{"from": f, "to": t, "ticks": k, "time_s": round(k * period_s, 6)}
                          for (f, t), k in sorted(pairs.items(), key=lambda kv: (-kv[1], kv[0]))]
    else:
        suffix = unit_suffix(unit)
        both = ~(np.isnan(config) | np.isnan(baseline))
        d = config[both] - baseline[both]
        names = [f"{m}_{suffix}" if suffix else m for m in ("max_abs", "mean_abs", "mean_diff")]
        values: list[float | None] = [None, None, None]
        if len(d):
            a = np.abs(d)
            values = [float(a.max()), float(a.sum() / len(d)), float(d.sum() / len(d))]
        out.update(zip(names, values, strict=True))
        out["ticks_valued"] = len(d)
    where = np.bincount(idx * WHERE_BINS // max(n, 1), minlength=WHERE_BINS) if n else np.zeros(
        WHERE_BINS, dtype=np.int64)
    out["where_ticks_differ"] = [int(x) for x in where[:WHERE_BINS]]
    return out


def compare_runs(config: RunOutputs, baseline: RunOutputs) -> dict[str, dict[str, Any]]:
    """Metrics of every signal published by either side, by key (sorted)."""
    if config.period_s != baseline.period_s:
        raise DataError(f"the two set-ups run at different loop periods ({config.period_s} s"
                        f" against {baseline.period_s} s): ticks cannot be compared one to one")
    if config.ticks != baseline.ticks:
        raise DataError(f"the two runs have {config.ticks} and {baseline.ticks} ticks: not the"
                        " same log")
    cs, bs = config.meta["signals"], baseline.meta["signals"]
    out: dict[str, dict[str, Any]] = {}
    for key in sorted(cs.keys() | bs.keys()):
        if key not in bs or key not in cs:
            side = "config" if key in cs else "baseline"
            out[key] = {"unit": (cs.get(key) or bs[key])["unit"],
                        "incomparable": f"published by the {side} set-up only"}
            continue
        if cs[key]["unit"] != bs[key]["unit"]:
            out[key] = {"unit": cs[key]["unit"], "incomparable":
                        f"units differ ({cs[key]['unit']!r} against {bs[key]['unit']!r})"}
            continue
        choices = cs[key]["choices"] or bs[key]["choices"]
        out[key] = compare_signal(config.held(key), baseline.held(key), config.period_s,
                                  cs[key]["unit"], choices)
    return out
