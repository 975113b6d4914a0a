"""``powerctl replay LOG --config F --out OUT.log [--realtime]``."""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from controller.cli_contract import (
    CAN_LOG_SUFFIXES,
    InputFile,
    OutputFile,
    atomic_path,
    positive_float,
    write_text_atomic,
)
from controller.commands import Command
from controller.errors import DataError, InputError
from sim_harness.progress import add_quiet_option, bar

if TYPE_CHECKING:

    from controller.runtime.controller import Controller
    from controller.runtime.loop import LoopStats
    from sim_harness.replay.engine import LimitSummary
    from sim_harness.replay.signals import SignalTable


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "log",
        type=InputFile(*CAN_LOG_SUFFIXES, what="CAN log file"),
        help="CAN log: .log (candump), .asc, .blf, .trc, .csv, .mf4, or the"
        " Align 't ID#HEX' millisecond trace (.trc)",
    )
    p.add_argument("--config", required=True, type=InputFile(".toml", what="vehicle config"),
                   help="vehicle config file (TOML)")
    p.add_argument(
        "--out",
        required=True,
        type=OutputFile(*CAN_LOG_SUFFIXES, what="CAN log file"),
        help="write every frame the controller sends here (format by suffix; .log = candump, "
        ".mf4 = ASAM MDF4 with the mf4 extra)",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--stepped",
        action="store_true",
        help="step the controller by log time, as fast as possible (default)",
    )
    mode.add_argument(
        "--realtime", action="store_true", help="honour the log's timestamps on the monotonic clock"
    )
    p.add_argument("--speed", type=positive_float, default=None,
                   help="real-time factor, with --realtime only (default 1)")
    p.add_argument("--duration", type=positive_float,
                   help="replay only the first DURATION seconds of the log")
    p.add_argument("--json", metavar="FILE", type=OutputFile(".json"),
                   help="write the summary as JSON")
    p.add_argument(
        "--signals",
        metavar="CSV",
        type=OutputFile(".csv"),
        help="write one row per tick: limits, reasons, estimates and every input",
    )
    add_quiet_option(p)


def _open_writer(path: Path, channel: str, shown: Path) -> Any:
    """The output log's writer for ``path`` (a temporary file beside ``shown``, the --out the
    user gave), chosen by suffix (.log: the fast candump writer)."""
    from controller.runtime.recorder import open_log_writer
    from sim_harness.replay.candump import CandumpWriter

    if path.suffix.lower() == ".log":
        return CandumpWriter(path, channel)
    return open_log_writer(path, shown)


def _run(args: argparse.Namespace) -> int:
    from controller.config.loader import load_settings
    from controller.runtime.controller import Controller
    from controller.runtime.dbc import load_settings_dbc
    from sim_harness.progress import set_quiet
    from sim_harness.replay.readers import read_frames, read_log

    if args.speed is not None and not args.realtime:
        raise InputError("--speed is the real-time factor: give it with --realtime")
    set_quiet(args.quiet)
    log_path = Path(args.log)
    settings = load_settings(args.config)
    controller = Controller(settings, load_settings_dbc(settings))
    # the log's first frame is read now: an empty or junk log fails before any output exists
    frames = read_log(log_path) if args.realtime else read_frames(log_path)
    with contextlib.ExitStack() as outputs:
        out_tmp = outputs.enter_context(atomic_path(args.out))
        signals_tmp = outputs.enter_context(atomic_path(args.signals)) if args.signals else None
        summary, stats, table, error, wall = _replay(
            args, controller, frames, out_tmp, signals_tmp)
        _print_report(summary, stats, controller, wall, Path(args.out))
        if args.json:
            write_text_atomic(args.json, json.dumps(_json_summary(
                summary, controller, table, wall), indent=2))
    if error is not None:
        raise error  # after the outputs: what was replayed before the bad line is kept
    return 0


def _replay(args: argparse.Namespace, controller: Controller, frames: Iterator[Any],
            out_path: Path, signals_path: Path | None
            ) -> tuple[LimitSummary, LoopStats | None, SignalTable | None, DataError | None,
                       float]:
    """Run the replay into the (temporary) output paths; a malformed line later in the log
    ends it with the error returned, not raised."""
    from sim_harness.replay.candump import CandumpWriter
    from sim_harness.replay.engine import LimitSummary, replay_realtime, replay_stepped
    from sim_harness.replay.signals import SignalTable

    # the bar first (it imports tqdm): nothing slow between opening the writer and the `try`
    # that stops it, so a Ctrl-C there leaves no output behind
    progress = bar(desc="replay", unit=" log s", total=args.duration)
    writer = _open_writer(out_path, controller.settings.bus.channel, Path(args.out))
    summary = LimitSummary()
    table = SignalTable(controller, signals_path) if (signals_path or args.json) else None
    error: DataError | None = None
    stats = None
    started = time.perf_counter()
    on_tick = _with_progress(table.on_tick if table else None, progress)
    try:
        if args.realtime:
            summary, stats = replay_realtime(
                controller, frames, writer.on_message_received, summary, args.speed or 1.0,
                args.duration, on_tick)
        else:
            # the candump writer takes a tick's frames in one call (the same lines)
            batched = writer.write_messages if isinstance(writer, CandumpWriter) else None
            replay_stepped(controller, frames, None if batched else writer.on_message_received,
                           summary, args.duration, on_tick, on_tick_outputs=batched)
    except DataError as exc:
        error = exc  # keep what was produced: the output is flushed and closed below
    finally:
        progress.close()
        writer.stop()
        if table is not None:
            table.close()
    return summary, stats, table, error, time.perf_counter() - started


def _with_progress(on_tick: Callable[[float], None] | None, progress: Any
                   ) -> Callable[[float], None] | None:
    """``on_tick`` plus a progress update every 100 ticks (``on_tick`` alone without a bar)."""
    if progress.disable:
        return on_tick
    ticks = 0
    first_s: float | None = None
    shown_s = 0.0

    def tick(t: float) -> None:
        nonlocal ticks, first_s, shown_s
        if on_tick is not None:
            on_tick(t)
        ticks += 1
        if ticks % 100 == 0:
            if first_s is None:
                first_s = t
            progress.update(t - first_s - shown_s)
            shown_s = t - first_s

    return tick


def _print_report(summary: LimitSummary, stats: LoopStats | None, controller: Controller,
                  wall: float, out_path: Path) -> None:
    for line in summary.lines():
        print(line)
    sm = controller.signal_map.counters
    print(
        f"frames decoded {sm.decoded}, unmapped {sm.unknown_id}, rejected {sm.rejected()}"
        f" (wrong DLC {sm.wrong_dlc}, out of DBC range {sm.out_of_dbc_range},"
        f" implausible {sm.implausible}, not finite {sm.not_finite})"
    )
    speed_x = summary.duration_s / wall if wall > 0 else float("inf")
    print(
        f"replay: {summary.frames_in / wall:,.0f} frames/s, {speed_x:,.0f}x real time"
        f" ({wall:.2f} s wall); output: {out_path}"
    )
    if stats is not None:
        print(
            f"real time: {stats.overruns} overruns, worst lateness"
            f" {1e3 * stats.worst_lateness_s:.1f} ms"
        )


def _json_summary(summary: LimitSummary, controller: Controller, table: SignalTable | None,
                  wall: float) -> dict[str, Any]:
    sm = controller.signal_map.counters
    return {
        "ticks": summary.ticks,
        "duration_s": summary.duration_s,
        "frames_in": summary.frames_in,
        "frames_out": summary.frames_out,
        "time_by_reason_s": summary.time_by_reason_s,
        "time_by_status_s": summary.time_by_status_s,
        "discharge_limit_a": [summary.discharge_min_a, summary.discharge_max_a],
        "charge_limit_a": [summary.charge_min_a, summary.charge_max_a],
        "frames_decoded": sm.decoded,
        "frames_unmapped": sm.unknown_id,
        "frames_rejected": sm.rejected(),
        "wall_s": wall,
        "frames_per_s": summary.frames_in / wall if wall > 0 else None,
        "x_realtime": summary.duration_s / wall if wall > 0 else None,
        "signal_ranges": table.ranges() if table is not None else None,
    }


COMMAND = Command(
    help="replay a CAN log through the controller and record what it sends",
    description=(
        "Feed a recorded CAN log through the controller — stepped by log time (deterministic, as"
        " fast as possible; the default) or in real time — and write every frame it sends."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
