"""The control step: receive one realistic tick's frames, run the models and limits, encode, send.

The frames come from the synthetic drive (BMS pack state and both inverters' status every tick,
the slower messages at their rates: ≈ 5.6 frames a tick), grouped into ticks the way the replay
engine groups them. Each sample is one whole tick timed with ``perf_counter_ns``; garbage
collection is disabled while measuring. ``control_step_cpu_us`` is the same tick on the thread's
CPU clock (``thread_time_ns``, read around it): where its p99 is far below the wall p99, the tail
is the scheduler (other processes), not the code.

Per stage (``Controller.stage_ns``): decode (the ``receive()`` calls), battery (input health +
EKF), motors (thermal networks), limits, encode, and send (python-can ``send`` through
:class:`BusIO` on a ``virtual`` bus with no listener: the library call and the counters, no copy
to a receiver).

The decode floor is cantools' own ``Message.decode`` (default arguments: every signal, scaling and
choices) of the same mapped frames, measured in the same run, tick by tick; ``step_over_floor`` is
the median step over the median floor of each run.

``python -m sim_harness.bench.loop_body`` prints the figures as JSON.
"""

from __future__ import annotations

import gc
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
from cantools.database.can import Database, Message

from controller.battery.params import CellParameters
from controller.config.loader import load_settings
from controller.config.settings import Settings
from controller.errors import DataError
from controller.runtime.bus_io import BusIO
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.bench.machine import hot_path_build
from sim_harness.bench.stats import summarize_runs, summarize_us
from sim_harness.synthetic import generate_frames

#: Tick stages in order; ``decode`` and ``send`` are timed around ``step()``, the rest inside it.
STAGES = ("decode", "battery", "motors", "limits", "encode", "send")

#: A frame stamped up to this much after a tick still belongs to it (as in the replay engine).
_TICK_TOLERANCE_S = 2e-5

_channels = itertools.count()


def tick_frames(settings: Settings, duration_s: float, seed: int = 1) -> list[list[can.Message]]:
    """Synthetic frames grouped by the control tick that receives them (replay-engine grouping)."""
    return group_ticks(list(generate_frames(settings, duration_s, seed=seed)),
                       settings.loop.period_s)


def group_ticks(frames: list[can.Message], period_s: float) -> list[list[can.Message]]:
    """Frames (time-ordered) grouped by the control tick that receives them."""
    t0 = frames[0].timestamp
    ticks: list[list[can.Message]] = [[]]
    k = 0
    for f in frames:
        while f.timestamp > t0 + k * period_s + _TICK_TOLERANCE_S:
            ticks.append([])
            k += 1
        ticks[-1].append(f)
    return ticks


def trace_ticks(settings: Settings, path: Path, duration_s: float | None = None
                ) -> list[list[can.Message]]:
    """The frames of a recorded CAN trace (any format ``powerctl replay`` reads; its first
    ``duration_s`` seconds when given) grouped by control tick."""
    from sim_harness.replay.readers import read_frames

    frames: list[can.Message] = []
    t0: float | None = None
    for t, arb, ext, data in read_frames(path):
        if t0 is None:
            t0 = t
        if duration_s is not None and t - t0 > duration_s:
            break
        frames.append(can.Message(timestamp=t, arbitration_id=arb, is_extended_id=ext, data=data))
    if not frames:
        raise DataError(f"{path}: no data frames to time")
    return group_ticks(frames, settings.loop.period_s)


def tick_time_s(ticks: list[list[can.Message]], settings: Settings, k: int) -> float:
    """Time [s] of tick ``k`` (log time of the first frame + k periods)."""
    return ticks[0][0].timestamp + k * settings.loop.period_s


def virtual_bus_io() -> BusIO:
    """A :class:`BusIO` on a private python-can ``virtual`` channel with no other listener."""
    channel = f"powerctl-bench-{next(_channels)}"
    return BusIO(lambda: can.Bus(interface="virtual", channel=channel, ignore_config=True))


def dbc_messages(db: Database) -> dict[tuple[int, bool], Message]:
    """The cantools message of every frame key (arbitration ID, extended) the DBCs define."""
    return {(m.frame_id, bool(m.is_extended_frame)): m for m in db.messages}


def cantools_messages(settings: Settings, db: Database, controller: Controller
                      ) -> dict[tuple[int, bool], Message]:
    """The cantools message of every mapped frame key (arbitration ID, extended)."""
    out: dict[tuple[int, bool], Message] = {}
    for m in controller.signal_map.messages:
        dbc_name = settings.messages[m.name].dbc_message or m.name
        out[(m.frame_id, m.is_extended)] = db.get_message_by_name(dbc_name)
    return out


@dataclass
class _StepSamples:
    """What the runs of :func:`bench_control_step` collect (ns per tick; one median per run)."""

    step_ns: list[int] = field(default_factory=list)
    cpu_ns: list[int] = field(default_factory=list)
    floor_ns: list[int] = field(default_factory=list)
    stage_ns: dict[str, list[int]] = field(default_factory=lambda: {s: [] for s in STAGES})
    ratios: list[float] = field(default_factory=list)
    step_medians: list[float] = field(default_factory=list)
    floor_medians: list[float] = field(default_factory=list)
    n_floor_frames: int = 0
    n_mapped: int = 0

    def add_run(self, run_step: list[int], run_floor: list[int]) -> None:
        """One run's ticks: pooled, and its step / floor ratio of medians."""
        s = summarize_us(run_step)["median"]
        f = summarize_us(run_floor)["median"]
        self.step_medians.append(s)
        self.floor_medians.append(f)
        self.ratios.append(s / f if f > 0 else float("nan"))
        self.step_ns.extend(run_step)
        self.floor_ns.extend(run_floor)


def _time_ticks(controller: Controller, ticks: list[list[can.Message]], times: list[float],
                lookup: list[list[Message | None]], send: Callable[[can.Message], Any],
                samples: _StepSamples) -> tuple[list[int], list[int]]:
    """One run (garbage collector off): each tick's step, CPU time and stages, then the cantools
    decode of the same frames; the step and floor ns per tick."""
    clock = time.perf_counter_ns
    cpu_clock = time.thread_time_ns
    gc_was = gc.isenabled()
    cpu_ns = samples.cpu_ns
    stage_ns = samples.stage_ns
    stages = [0] * 5
    controller.stage_ns = stages
    receive = controller.receive
    step = controller.step
    run_step: list[int] = []
    run_floor: list[int] = []
    gc.collect()
    gc.disable()
    for k, tick in enumerate(ticks):
        t = times[k]
        c0 = cpu_clock()
        a = clock()
        for m in tick:
            receive(m, t)
        for out in step(t):
            send(out)
        b = clock()
        cpu_ns.append(cpu_clock() - c0)
        run_step.append(b - a)
        stage_ns["decode"].append(stages[0] - a)
        stage_ns["battery"].append(stages[1] - stages[0])
        stage_ns["motors"].append(stages[2] - stages[1])
        stage_ns["limits"].append(stages[3] - stages[2])
        stage_ns["encode"].append(stages[4] - stages[3])
        stage_ns["send"].append(b - stages[4])
        # the floor: cantools decode of the same frames, right after
        msgs = lookup[k]
        a = clock()
        for m, msg in zip(tick, msgs, strict=True):
            if msg is not None:
                msg.decode(bytes(m.data))
        run_floor.append(clock() - a)
    if gc_was:
        gc.enable()
    return run_step, run_floor


def _step_record(samples: _StepSamples, ticks: list[list[can.Message]], repeats: int,
                 floor: str) -> dict[str, Any]:
    """The section's figures from the collected samples."""
    stage_ns = samples.stage_ns
    n_frames = sum(len(t) for t in ticks)
    decode_total_s = sum(stage_ns["decode"]) / 1e9
    decode_median_us = summarize_us(stage_ns["decode"])["median"]
    return {
        "control_step_us": summarize_us(samples.step_ns),
        "control_step_cpu_us": summarize_us(samples.cpu_ns),
        "stages_us": {s: summarize_us(v) for s, v in stage_ns.items()},
        "decode_floor_us": summarize_us(samples.floor_ns),
        "step_over_floor": summarize_runs(samples.ratios),
        "control_step_median_by_run_us": summarize_runs(samples.step_medians),
        "decode_floor_median_by_run_us": summarize_runs(samples.floor_medians),
        "frames_per_tick": n_frames / len(ticks),
        "mapped_frames_per_tick": samples.n_mapped / len(ticks),
        "unmapped_frames_per_tick": (n_frames - samples.n_mapped) / len(ticks),
        "floor_frames_per_tick": samples.n_floor_frames / len(ticks),
        "frames_decoded_per_s": (n_frames / len(ticks) / decode_median_us * 1e6
                                 if decode_median_us > 0 else None),
        "frames_decoded_per_s_mean": (n_frames * repeats / decode_total_s) if decode_total_s
        else None,
        "ticks_per_run": len(ticks),
        "runs": repeats,
        "send": "BusIO.send on a python-can virtual bus with no listener",
        "floor_frames": floor,
        "hot_path": hot_path_build(),
    }


def bench_control_step(config: str, duration_s: float = 60.0, repeats: int = 3,
                       ticks: list[list[can.Message]] | None = None,
                       floor: str = "mapped", cell: CellParameters | None = None) -> dict[str, Any]:
    """Time whole control ticks, per stage, and the cantools decode floor of the same frames.

    ``repeats`` runs, each with a fresh controller over the same ``duration_s`` of ticks; the
    per-tick figures pool every run, the ratios are one value per run. ``floor``: ``"mapped"``
    decodes the frames the controller maps (the synthetic drive carries nothing else);
    ``"dbc"`` every frame the configured DBCs define (a recorded bus also carries messages the
    controller ignores, which a decode-everything loop pays for). ``cell``: run this cell model
    instead of the configured file's.
    """
    settings = load_settings(config)
    db = load_settings_dbc(settings)
    if ticks is None:
        ticks = tick_frames(settings, duration_s)
    times = [tick_time_s(ticks, settings, k) for k in range(len(ticks))]
    samples = _StepSamples()
    gc_was = gc.isenabled()
    bus = virtual_bus_io()
    try:
        for _ in range(repeats):
            controller = Controller(settings, db, cell)
            messages = (dbc_messages(db) if floor == "dbc"
                        else cantools_messages(settings, db, controller))
            lookup = [[messages.get((m.arbitration_id, m.is_extended_id)) for m in tick]
                      for tick in ticks]
            run_step, run_floor = _time_ticks(controller, ticks, times, lookup, bus.send, samples)
            samples.n_floor_frames = sum(1 for row in lookup for x in row if x is not None)
            mapped = controller.signal_map.message_for
            samples.n_mapped = sum(1 for tick in ticks for m in tick
                                   if mapped(m.arbitration_id, m.is_extended_id) is not None)
            samples.add_run(run_step, run_floor)
    finally:
        if gc_was:
            gc.enable()
        bus.shutdown()
    return _step_record(samples, ticks, repeats, floor)


#: The recorded bus of the real-trace scenario (Align AR23, ../shared/reference; not copied).
AR23_TRACE = Path("../shared/reference/can-logs/align-ar23/formatted_data.trc")


def bench_control_step_real_trace(repo: Path, repeats: int = 3, duration_s: float | None = None
                                  ) -> dict[str, Any]:
    """The control step on a real car's recorded bus: the Align AR23 trace through
    ``config/align_ar23.toml`` (one Cascadia inverter, an Orion BMS; stand-in cell and motor
    models), floor = cantools decode of every frame its DBCs define. None-valued with the reason
    where the reference folder is absent."""
    config = repo / "config" / "align_ar23.toml"
    trace = (repo / AR23_TRACE).resolve()
    if not trace.is_file():
        return {"skipped": f"{trace} not found (the reference traces live in ../shared)"}
    settings = load_settings(str(config))
    ticks = trace_ticks(settings, trace, duration_s)
    result = bench_control_step(str(config), repeats=repeats, ticks=ticks, floor="dbc")
    result["trace"] = str(trace)
    result["config"] = str(config)
    return result


def main() -> None:
    """Print the loop-body figures (``python -m sim_harness.bench.loop_body``)."""
    import json
    import sys

    repo = Path(__file__).resolve().parents[2]
    if "--real-trace" in sys.argv[1:]:
        print(json.dumps(bench_control_step_real_trace(repo), indent=2))
    else:
        print(json.dumps(bench_control_step(str(repo / "config" / "et17.toml")), indent=2))


if __name__ == "__main__":
    main()
