"""Replay engine: drive a :class:`Controller` from a log, stepped by log time or in real time.

Tick k runs at ``t0 + k·period`` (t0 = the first frame's timestamp); every frame with a timestamp
≤ that tick time is received first, stamped with the tick time — exactly what the live loop does
when it drains the bus at the start of a tick. Stepped mode is deterministic and as fast as
possible; real-time mode waits for each tick's absolute deadline on the monotonic clock (after a
stall it skips ahead to the grid, it does not burst).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import can

from controller.limits.reasons import Reason, Status
from controller.runtime.controller import Controller
from controller.runtime.loop import LoopStats
from sim_harness.replay.candump import RawFrame

#: Names of the reason and status codes (``Reason(code).name`` without the enum call per tick).
_REASON_NAMES: dict[int, str] = {int(r): r.name for r in Reason}
_STATUS_NAMES: dict[int, str] = {int(s): s.name for s in Status}


@dataclass
class LimitSummary:
    """What the controller published over a run."""

    ticks: int = 0
    duration_s: float = 0.0
    time_by_reason_s: dict[str, float] = field(default_factory=dict)
    time_by_status_s: dict[str, float] = field(default_factory=dict)
    discharge_min_a: float = math.inf
    discharge_max_a: float = 0.0
    charge_min_a: float = math.inf
    charge_max_a: float = 0.0
    motor_min_a: float = math.inf
    frames_in: int = 0
    frames_out: int = 0

    def add(self, controller: Controller, dt_s: float) -> None:
        """Account one tick of ``dt_s`` seconds."""
        out = controller.last_output
        if out is None:
            return
        self.ticks += 1
        self.duration_s += dt_s
        reason = out.discharge_reason
        r = _REASON_NAMES.get(reason) or Reason(reason).name
        by_reason = self.time_by_reason_s
        by_reason[r] = by_reason.get(r, 0.0) + dt_s
        status = out.status
        st = _STATUS_NAMES.get(status) or Status(status).name
        by_status = self.time_by_status_s
        by_status[st] = by_status.get(st, 0.0) + dt_s
        # the same results as min()/max() (the first argument wins ties and NaN)
        x = out.discharge_current_a
        if x < self.discharge_min_a:
            self.discharge_min_a = x
        if x > self.discharge_max_a:
            self.discharge_max_a = x
        x = out.charge_current_a
        if x < self.charge_min_a:
            self.charge_min_a = x
        if x > self.charge_max_a:
            self.charge_max_a = x
        if out.motor_current_a:
            x = min(out.motor_current_a)
            if x < self.motor_min_a:
                self.motor_min_a = x

    def lines(self) -> list[str]:
        """A short human-readable report."""
        rows = [
            f"ticks: {self.ticks}, simulated time {self.duration_s:.1f} s,"
            f" frames in {self.frames_in}, out {self.frames_out}",
            f"discharge limit: {self.discharge_min_a:.1f} .. {self.discharge_max_a:.1f} A;"
            f" charge limit: {self.charge_min_a:.1f} .. {self.charge_max_a:.1f} A",
            "binding reason of the discharge limit (share of time):",
        ]
        total = max(self.duration_s, 1e-12)
        for name, t in sorted(self.time_by_reason_s.items(), key=lambda kv: -kv[1]):
            rows.append(f"  {name:<24} {100 * t / total:6.2f} %  ({t:.1f} s)")
        rows.append(
            "status: "
            + ", ".join(
                f"{k} {100 * v / total:.1f} %" for k, v in sorted(self.time_by_status_s.items())
            )
        )
        return rows


OutputSink = Callable[[can.Message], None]
#: A sink for all of a tick's sent frames in one call (e.g. ``CandumpWriter.write_messages``).
TickOutputSink = Callable[[list[can.Message]], None]

#: A frame stamped up to this much after a tick still belongs to it: log formats quantise
#: timestamps (BLF to 10 µs), and a frame exactly on the grid must not flip to the next tick.
TICK_TOLERANCE_S = 20e-6


def replay_stepped(
    controller: Controller,
    frames: Iterable[can.Message | RawFrame],
    on_output: OutputSink | None,
    summary: LimitSummary | None = None,
    duration_s: float | None = None,
    on_tick: Callable[[float], None] | None = None,
    *,
    on_tick_outputs: TickOutputSink | None = None,
) -> LimitSummary:
    """Run the controller over ``frames`` in log time; every sent frame goes to ``on_output``,
    or each tick's frames in one call to ``on_tick_outputs`` (give exactly one of the two).

    ``frames`` are :class:`can.Message` or ``(timestamp_s, id, is_extended, data)`` tuples
    (:func:`sim_harness.replay.readers.read_frames`, the fast path for long logs).
    """
    if (on_output is None) == (on_tick_outputs is None):
        raise ValueError("replay_stepped: give exactly one of on_output and on_tick_outputs")
    summary = summary or LimitSummary()
    period = controller.settings.loop.period_s
    ingest = controller.signal_map.ingest
    step = controller.step
    add = summary.add
    max_age_s = math.inf if duration_s is None else duration_s
    t0: float | None = None
    k = 0
    tick_s = 0.0
    limit_s = 0.0  # tick_s + TICK_TOLERANCE_S: frames stamped above it belong to a later tick
    n_in = n_out = 0
    data: bytes | bytearray

    def run_tick(t_s: float) -> int:
        """One control tick at ``t_s``: outputs to the sink, summary, hook; frames sent."""
        out = step(t_s)
        if on_tick_outputs is not None:
            on_tick_outputs(out)
        elif on_output is not None:
            for msg in out:
                on_output(msg)
        add(controller, period)
        if on_tick is not None:
            on_tick(t_s)
        return len(out)

    try:
        for item in frames:
            if type(item) is tuple:
                ts, arb, ext, data = item
            elif isinstance(item, can.Message):
                if item.is_error_frame or item.is_remote_frame:
                    continue
                ts, arb, ext, data = (
                    item.timestamp,
                    item.arbitration_id,
                    item.is_extended_id,
                    item.data,
                )
            else:
                ts, arb, ext, data = item
            if t0 is None:
                t0 = tick_s = ts
                limit_s = tick_s + TICK_TOLERANCE_S
            if ts - t0 > max_age_s:
                break
            while ts > limit_s:
                n_out += run_tick(tick_s)
                k += 1
                tick_s = t0 + k * period
                limit_s = tick_s + TICK_TOLERANCE_S
            n_in += 1
            ingest(arb, ext, data, tick_s)
        if t0 is not None:  # the tick that consumes the last frames
            n_out += run_tick(tick_s)
    finally:
        summary.frames_in += n_in
        summary.frames_out += n_out
    return summary


def replay_realtime(
    controller: Controller,
    frames: Iterable[can.Message],
    on_output: OutputSink,
    summary: LimitSummary | None = None,
    speed: float = 1.0,
    duration_s: float | None = None,
    on_tick: Callable[[float], None] | None = None,
) -> tuple[LimitSummary, LoopStats]:
    """Honour the log's timestamps on the monotonic clock (``speed`` × real time); the first
    ``duration_s`` of log time only (all of it for None); ``on_tick(t)`` after every tick, as
    in :func:`replay_stepped`."""
    summary = summary or LimitSummary()
    stats = LoopStats()
    period = controller.settings.loop.period_s
    it = iter(frames)
    pending = next(it, None)
    if pending is None:
        return summary, stats
    t0_log = pending.timestamp
    end_log = math.inf if duration_s is None else t0_log + duration_s
    t0_wall = time.monotonic()
    k = 0
    while pending is not None:
        tick_log = t0_log + k * period
        if tick_log > end_log + TICK_TOLERANCE_S:
            break
        deadline = t0_wall + (tick_log - t0_log) / speed
        now = time.monotonic()
        if deadline > now:
            time.sleep(deadline - now)
        lateness = time.monotonic() - deadline
        stats.worst_lateness_s = max(stats.worst_lateness_s, lateness)
        while pending is not None and pending.timestamp <= tick_log + TICK_TOLERANCE_S:
            if pending.timestamp > end_log:
                pending = None  # past the requested duration: this tick is the last
                break
            summary.frames_in += 1
            controller.receive(pending, tick_log)
            pending = next(it, None)
        for msg in controller.step(tick_log):
            on_output(msg)
            summary.frames_out += 1
        summary.add(controller, period)
        if on_tick is not None:
            on_tick(tick_log)
        stats.ticks += 1
        finished = time.monotonic()
        k += 1
        next_deadline = t0_wall + k * period / speed
        if finished > next_deadline:
            stats.overruns += 1
            k_next = math.floor((finished - t0_wall) * speed / period) + 1
            stats.skipped_ticks += max(0, k_next - k)
            k = max(k, k_next)
    return summary, stats
