"""CPU time per stage of the closed loop (``powerctl sim endurance --stage-times``).

Each stage callable of the loop is wrapped so its calls are timed with the thread's CPU clock
(``time.thread_time``: the time other processes hold the core is not counted, unlike the wall
clock). The clock costs ≈ 0.5 µs a read, more than some stages: the cost of one read, measured at
the start, is taken off every timed call, and the figures are per tick averages. The wrappers add
work of their own, so a timed run is slower than a plain one; compare stages within one run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: Stage names in loop order (the keys of the summary's ``tick_stage_cpu_us``).
STAGES: tuple[str, ...] = ("bms_refresh", "sensor_frames", "controller_receive",
                           "controller_step", "can_log", "limit_decode", "plant_advance")


class StageTimer:
    """Accumulates the CPU time of wrapped callables by stage name."""

    def __init__(self, calibration_reads: int = 20000) -> None:
        self._clock = time.thread_time
        clock = self._clock
        t0 = clock()
        for _ in range(calibration_reads):
            clock()
        #: CPU seconds one clock read costs (taken off every timed call).
        self.read_s = (clock() - t0) / calibration_reads
        self.cpu_s = dict.fromkeys(STAGES, 0.0)
        self.calls = dict.fromkeys(STAGES, 0)
        # what a timed call of a no-op costs outside its stage (taken off "other")
        self.cpu_s["_calibration"], self.calls["_calibration"] = 0.0, 0
        noop = self.wrap("_calibration", _noop)
        t0 = clock()
        for _ in range(calibration_reads):
            noop()
        total = (clock() - t0) / calibration_reads
        #: CPU seconds a timed call costs outside the time it adds to its stage.
        self.overhead_s = total - self.cpu_s.pop("_calibration") / calibration_reads
        del self.calls["_calibration"]

    def wrap(self, stage: str, fn: F) -> F:
        """``fn`` with its calls' CPU time added to ``stage``."""
        clock, acc, calls, read = self._clock, self.cpu_s, self.calls, self.read_s

        def timed(*args: Any) -> Any:
            t0 = clock()
            out = fn(*args)
            acc[stage] += clock() - t0 - read
            calls[stage] += 1
            return out

        return timed  # type: ignore[return-value]

    def per_tick_us(self, ticks: int, loop_cpu_s: float) -> dict[str, float]:
        """Per-tick CPU µs of every stage, ``other`` (the loop's own bookkeeping), ``timers``
        (what the timing itself cost) and ``total`` (the timed run's loop, all included)."""
        n = max(1, ticks)
        out = {k: round(v / n * 1e6, 2) for k, v in self.cpu_s.items()}
        timers = sum(self.calls.values()) * self.overhead_s
        out["other"] = round((loop_cpu_s - sum(self.cpu_s.values()) - timers) / n * 1e6, 2)
        out["timers"] = round(timers / n * 1e6, 2)
        out["total"] = round(loop_cpu_s / n * 1e6, 2)
        return out


def _noop() -> None:
    return None
