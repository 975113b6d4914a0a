"""Combining constraints: minimum with the binding reason, hysteresis, slew-limited increases."""

from __future__ import annotations

import math

from controller.limits.reasons import Reason


class ReasonedMinimum:
    """Minimum over candidate limits that remembers which one binds.

    Hysteresis: the previously binding reason is kept while its candidate is within
    ``hysteresis`` of the minimum, so two near-equal constraints do not make the reason flap.
    The value is always the true minimum; only the reported reason is held.
    """

    __slots__ = ("_best", "_best_reason", "_prev_reason", "_prev_value", "hysteresis")

    def __init__(self, hysteresis: float) -> None:
        self.hysteresis = hysteresis
        self._prev_reason = Reason.NONE
        self._best = 0.0
        self._best_reason = Reason.NONE
        self._prev_value = 0.0

    def start(self, value: float, reason: Reason) -> None:
        """Begin a new tick with the first candidate."""
        self._best = value
        self._best_reason = reason
        self._prev_value = value if reason is self._prev_reason else float("inf")

    def offer(self, value: float, reason: Reason) -> None:
        """Offer one more candidate limit."""
        if reason is self._prev_reason:
            self._prev_value = value
        if value < self._best:
            self._best = value
            self._best_reason = reason

    def finish(self) -> tuple[float, Reason]:
        """(minimum value, reason reported for it) for this tick."""
        reason = self._best_reason
        if (
            self._prev_reason is not Reason.NONE
            and reason is not self._prev_reason
            and self._prev_value <= self._best + self.hysteresis
        ):
            reason = self._prev_reason
        self._prev_reason = reason
        return self._best, reason

    def of_two(
        self, value_a: float, reason_a: Reason, value_b: float, reason_b: Reason
    ) -> tuple[float, Reason]:
        """``start(value_a, reason_a)``, ``offer(value_b, reason_b)``, ``finish()`` in one call."""
        prev = self._prev_reason
        best, reason = (value_b, reason_b) if value_b < value_a else (value_a, reason_a)
        if prev is not Reason.NONE and reason is not prev:
            held = value_b if prev is reason_b else (value_a if prev is reason_a else math.inf)
            if held <= best + self.hysteresis:
                reason = prev
        self._prev_reason = reason
        return best, reason

    def force(self, reason: Reason) -> None:
        """Forget the held reason (after a fault the reason must be the fault's)."""
        self._prev_reason = reason


class SlewLimiter:
    """Increases at most ``rate_per_s``; decreases immediately; never negative."""

    __slots__ = ("rate_per_s", "value")

    def __init__(self, rate_per_s: float, initial: float = 0.0) -> None:
        self.rate_per_s = rate_per_s
        self.value = max(0.0, initial)

    def update(self, target: float, dt_s: float) -> float:
        """Move toward ``target`` and return the new (published) value."""
        target = target if target > 0.0 else 0.0
        if target <= self.value:
            self.value = target
        else:
            step = self.rate_per_s * dt_s
            self.value = target if target - self.value <= step else self.value + step
        return self.value
