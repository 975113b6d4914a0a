"""The CI gate: ``--fail-if "SIGNAL.METRIC OP NUMBER"`` conditions, evaluated on every log.

Grammar (one condition per ``--fail-if``; a run fails when any condition holds on any log)::

    condition := signal "." metric op number
    signal    := a published signal's key (DischargeCurrentLimit, ActiveConstraint, ...) | "*"
    metric    := ticks_differ | differ_fraction | first_differ_s
               | max_abs_<unit> | mean_abs_<unit> | mean_diff_<unit>   (numeric signals)
    op        := ">" | ">=" | "<" | "<=" | "==" | "!="
    number    := a decimal number (1, 0.5, 2e-3)

``*`` stands for every signal that has the metric. A metric with no value on a log (a signal
that never differs has no ``first_differ_s``; no tick with both values has no ``max_abs_a``) does
not trigger the condition.
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from controller.errors import InputError

OPERATORS: dict[str, Callable[[float, float], bool]] = {
    ">=": operator.ge, "<=": operator.le, "==": operator.eq, "!=": operator.ne,
    ">": operator.gt, "<": operator.lt,
}
_CONDITION = re.compile(
    r"^\s*(?P<signal>\*|[A-Za-z_][A-Za-z0-9_]*)\.(?P<metric>[a-z_][a-z0-9_]*)\s*"
    r"(?P<op>>=|<=|==|!=|>|<)\s*(?P<number>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")
GRAMMAR = ("SIGNAL.METRIC OP NUMBER, OP one of > >= < <= == !="
           " (e.g. 'DischargeCurrentLimit.max_abs_a > 5')")


@dataclass(frozen=True)
class Condition:
    """One parsed ``--fail-if`` condition."""

    text: str
    signal: str
    metric: str
    op: str
    threshold: float

    def holds(self, value: float) -> bool:
        """Whether ``value`` meets the condition (the gate fails)."""
        return OPERATORS[self.op](value, self.threshold)


def parse_condition(text: str, metrics: Mapping[str, Sequence[str]]) -> Condition:
    """Parse one condition; ``metrics`` = the metric names of each known signal. One-line
    InputError for a grammar error, an unknown signal or a metric the signal lacks."""
    m = _CONDITION.match(text)
    if m is None:
        raise InputError(f"--fail-if {text!r}: expected {GRAMMAR}")
    signal, metric, op = m["signal"], m["metric"], m["op"]
    threshold = float(m["number"])
    if not math.isfinite(threshold):
        raise InputError(f"--fail-if {text!r}: the threshold must be a finite number")
    if signal == "*":
        if not any(metric in names for names in metrics.values()):
            every = sorted({n for names in metrics.values() for n in names})
            raise InputError(f"--fail-if {text!r}: no signal has the metric '{metric}'"
                             f" (expected one of: {', '.join(every)})")
    elif signal not in metrics:
        raise InputError(f"--fail-if {text!r}: unknown signal '{signal}' (expected one of:"
                         f" {', '.join(sorted(metrics))}, or *)")
    elif metric not in metrics[signal]:
        raise InputError(f"--fail-if {text!r}: {signal} has no metric '{metric}' (expected one"
                         f" of: {', '.join(metrics[signal])})")
    return Condition(text.strip(), signal, metric, op, threshold)


def violations(conditions: Sequence[Condition], result: Mapping[str, Any]
               ) -> list[dict[str, Any]]:
    """The conditions that hold on one compared log: condition, signal and value each."""
    out = []
    signals: Mapping[str, Mapping[str, Any]] = result.get("signals", {})
    for cond in conditions:
        keys = sorted(signals) if cond.signal == "*" else [cond.signal]
        for key in keys:
            value = signals.get(key, {}).get(cond.metric)
            if isinstance(value, (int, float)) and cond.holds(float(value)):
                out.append({"condition": cond.text, "signal": key, "value": value})
    return out
