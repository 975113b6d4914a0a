"""``powerctl replay LOG --config F --out OUT.log [--realtime]``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from controller.commands import Command
from controller.errors import DataError


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "log",
        help="CAN log: .log (candump), .asc, .blf, .trc, .csv, .mf4, or the"
        " Align 't ID#HEX' millisecond trace",
    )
    p.add_argument("--config", required=True, help="vehicle config file (TOML)")
    p.add_argument(
        "--out",
        required=True,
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
    p.add_argument("--speed", type=float, default=1.0, help="real-time factor for --realtime")
    p.add_argument("--duration", type=float, help="replay only the first DURATION seconds")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    p.add_argument(
        "--signals",
        metavar="CSV",
        help="write one row per tick: limits, reasons, estimates and every input",
    )


def _run(args: argparse.Namespace) -> int:
    from controller.config.loader import load_settings
    from controller.runtime.controller import Controller
    from controller.runtime.dbc import load_settings_dbc
    from controller.runtime.recorder import open_log_writer
    from sim_harness.replay.candump import CandumpWriter
    from sim_harness.replay.engine import LimitSummary, replay_realtime, replay_stepped
    from sim_harness.replay.readers import read_frames, read_log
    from sim_harness.replay.signals import SignalTable

    log_path = Path(args.log)
    if not log_path.is_file():
        raise DataError(f"{log_path}: log file not found")
    if args.speed <= 0:
        raise DataError(f"--speed must be positive, got {args.speed}")
    settings = load_settings(args.config)
    controller = Controller(settings, load_settings_dbc(settings))
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    channel = settings.bus.channel
    writer = (
        CandumpWriter(out_path, channel)
        if out_path.suffix.lower() == ".log"
        else open_log_writer(out_path)
    )
    summary = LimitSummary()
    table = SignalTable(controller, args.signals) if (args.signals or args.json) else None
    started = time.perf_counter()
    error: DataError | None = None
    stats = None
    try:
        if args.realtime:
            summary, stats = replay_realtime(
                controller, read_log(log_path), writer.on_message_received, summary, args.speed
            )
        else:
            # the candump writer takes a tick's frames in one call (the same lines)
            batched = writer.write_messages if isinstance(writer, CandumpWriter) else None
            replay_stepped(
                controller,
                read_frames(log_path),
                None if batched else writer.on_message_received,
                summary,
                args.duration,
                table.on_tick if table else None,
                on_tick_outputs=batched,
            )
    except DataError as exc:
        error = exc  # keep what was produced: the output is flushed and closed below
    finally:
        writer.stop()
        if table is not None:
            table.close()
    wall = time.perf_counter() - started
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
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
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
                    "x_realtime": speed_x,
                    "signal_ranges": table.ranges() if table is not None else None,
                },
                indent=2,
            )
        )
    if error is not None:
        raise error
    return 0


COMMAND = Command(
    help="replay a CAN log through the controller and record what it sends",
    description=(
        "Feed a recorded CAN log through the controller — stepped by log time (deterministic, as"
        " fast as possible; the default) or in real time — and write every frame it sends."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
