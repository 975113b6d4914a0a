"""What limited the car, tick by tick: the one accounting behind the summary's
``time_limited_s`` and the shading of ``limits.png``.

The closed loop appends ``(tick, cut)`` whenever the cause of the torque cut changes (the cut of
tick k holds over [k·period, (k+1)·period)); :func:`limited_spans` turns that run-length record
into time spans per cause, and :func:`time_limited_s` sums them. The plot shades exactly these
spans, so its shaded time per cause equals the summary's figure.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass

from sim_harness.sim.powertrain import CUT_NONE, cut_name


@dataclass(frozen=True)
class LimitedSpan:
    """[start_s, end_s): the car's torque was cut by ``cause`` (a reason name, ``REGEN_…`` on
    the charge side)."""

    start_s: float
    end_s: float
    cause: str

    @property
    def duration_s(self) -> float:
        """end − start [s]."""
        return self.end_s - self.start_s


class CutRecord:
    """Run-length record of the cut cause per simulated tick (append only on a change)."""

    def __init__(self) -> None:
        self.ticks = array("q")
        self.codes = array("q")
        self.last = CUT_NONE

    def note(self, tick: int, code: int) -> None:
        """The cut of ``tick`` (call for every tick simulated; cheap when it does not change)."""
        if code != self.last:
            self.ticks.append(tick)
            self.codes.append(code)
            self.last = code


def limited_spans(record: CutRecord, n_ticks: int, period_s: float) -> list[LimitedSpan]:
    """Spans of the ticks ``0 … n_ticks − 1`` with a cut, in time order."""
    out: list[LimitedSpan] = []
    if not record.ticks:
        return out
    ends = [*record.ticks[1:], n_ticks]
    for start, end, code in zip(record.ticks, ends, record.codes, strict=True):
        if code != CUT_NONE and end > start:
            out.append(LimitedSpan(start * period_s, end * period_s, cut_name(code)))
    return out


def time_limited_s(spans: list[LimitedSpan]) -> dict[str, float]:
    """Total time [s] per cause, sorted by name."""
    total: dict[str, float] = {}
    for s in spans:
        total[s.cause] = total.get(s.cause, 0.0) + s.duration_s
    return dict(sorted(total.items()))
