"""``powerctl run``: the vehicle service — CAN in, fixed-step loop, limits out.

Opens the bus from config or the command line (any python-can interface, ``ignore_config=True``),
runs the controller every ``loop.period_s`` on absolute monotonic deadlines, and on SIGTERM/SIGINT
sends a last frame with ``Status = FAULT`` (reason SHUTDOWN), flushes the recording and exits 0.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType
from typing import TYPE_CHECKING

import can

from controller.cli_contract import (
    CAN_LOG_SUFFIXES,
    EXIT_BAD_INPUT,
    InputFile,
    OutputFile,
    can_interface,
    key_value,
    one_line,
    positive_int,
)
from controller.commands import Command
from controller.config.loader import load_settings
from controller.config.settings import Settings
from controller.runtime.boot_frame import read_boot_frame, write_boot_frame
from controller.runtime.bus_io import BusIO, bus_factory
from controller.runtime.clock import Clock, MonotonicClock
from controller.runtime.loop import FixedStepLoop
from controller.runtime.realtime import apply_realtime
from controller.runtime.recorder import FrameRecorder
from controller.runtime.watchdog import SystemdNotifier
from controller.telemetry.switch import add_telemetry_arguments, telemetry_settings

if TYPE_CHECKING:
    from controller.runtime.controller import Controller
    from controller.telemetry.publisher import TelemetryPublisher

log = logging.getLogger("powerctl")


#: Largest share of overrun ticks in a watchdog interval that still counts as "meeting deadlines".
MAX_OVERRUN_SHARE = 0.05


def deadlines_met(ticks: int, overruns: int) -> bool:
    """Whether the loop met its deadlines over an interval: it ran, and overran rarely.

    One late tick (a VM or GC stall) must not get the controller killed; a loop that is stuck
    (no ticks) or late on more than ``MAX_OVERRUN_SHARE`` of its ticks must.
    """
    return ticks > 0 and overruns <= max(1, int(MAX_OVERRUN_SHARE * ticks))


class ControllerService:
    """The controller bound to a bus, a clock and (optionally) a recorder."""

    def __init__(
        self,
        settings: Settings,
        bus_io: BusIO,
        clock: Clock | None = None,
        recorder: FrameRecorder | None = None,
        notifier: SystemdNotifier | None = None,
        telemetry_port: int | None = None,
        stop_event: threading.Event | None = None,
    ) -> None:
        # the models, numpy and cantools: imported here, after the boot frame went out (_run)
        from controller.runtime.controller import Controller
        from controller.runtime.dbc import load_settings_dbc

        self.settings = settings
        self.controller: Controller = Controller(settings, load_settings_dbc(settings))
        self.bus_io = bus_io
        self.clock = clock or MonotonicClock()
        self.recorder = recorder
        self.notifier = notifier or SystemdNotifier({})
        self.stop_event = stop_event or threading.Event()
        self.loop = FixedStepLoop(self.clock, settings.loop.period_s, self._tick)
        self.telemetry: TelemetryPublisher | None = None
        if settings.telemetry.enabled:
            from controller.telemetry.publisher import TelemetryPublisher

            self.telemetry = TelemetryPublisher(
                settings.telemetry, settings.vehicle.name, settings.loop.period_s,
                base_dir=settings.base_dir, port=telemetry_port,
            )
            self.telemetry.attach(self.controller, self.loop.stats, bus_io.counters)
        self._last_pet_s = -1e9
        self._overruns_at_pet = 0
        self._ticks_at_pet = 0
        rec = recorder

        if rec is None:

            def on_frame(msg: can.Message) -> None:
                self.controller.receive(msg, self._now)
        else:

            def on_frame(msg: can.Message) -> None:
                self.controller.receive(msg, self._now)
                rec.record(msg, True)

        self._on_frame: Callable[[can.Message], None] = on_frame
        self._now = 0.0

    def _tick(self, now_s: float) -> None:
        self._now = now_s
        self.bus_io.drain(now_s, self._on_frame)
        frames = self.controller.step(now_s)
        send = self.bus_io.send
        rec = self.recorder
        for msg in frames:
            send(msg)
            if rec is not None:
                rec.record(msg, False)
        self.controller.output_stalled = self.bus_io.tx_stalled
        n = self.notifier
        if (
            n.enabled
            and n.watchdog_interval_s
            and now_s - self._last_pet_s >= n.watchdog_interval_s
        ):
            if deadlines_met(
                self.loop.stats.ticks - self._ticks_at_pet,
                self.loop.stats.overruns - self._overruns_at_pet,
            ):
                n.notify("WATCHDOG=1")
            self._overruns_at_pet = self.loop.stats.overruns
            self._ticks_at_pet = self.loop.stats.ticks
            self._last_pet_s = now_s
        t = self.telemetry
        if t is not None:
            t.offer(now_s)
            for name, value in t.poll_commands():
                self._apply_command(name, value)

    def _apply_command(self, name: str, value: float) -> None:
        """A remote command accepted by the telemetry gate, applied at a tick boundary."""
        if name == "race_distance_m":
            self.controller.range.set_race_distance_m(value)

    def run(self, max_ticks: int | None = None) -> int:
        """Run until stopped (signal or ``stop_event``); send the shutdown frame; return 0."""
        self.notifier.notify("READY=1")
        if self.telemetry is not None:
            self.telemetry.start()
        try:
            self.loop.run(self.stop_event.is_set, max_ticks)
        finally:
            self.shutdown()
        return 0

    def shutdown(self) -> None:
        """Last frame with Status = FAULT, then flush the recording and close the bus."""
        now = self.clock.now()
        for msg in self.controller.shutdown_frames(now):
            self.bus_io.send(msg)
            if self.recorder is not None:
                self.recorder.record(msg, False)
        self.notifier.notify("STOPPING=1")
        if self.recorder is not None:
            self.recorder.close()
        if self.telemetry is not None:
            self.telemetry.stop()
        self.bus_io.shutdown()
        self.notifier.close()


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=InputFile(".toml"),
                   help="vehicle config file (TOML)")
    p.add_argument("--interface", type=can_interface,
                   help="python-can interface (overrides bus.interface), e.g. socketcan")
    p.add_argument("--channel", help="bus channel (overrides bus.channel), e.g. can0")
    p.add_argument("--bitrate", type=positive_int, help="bitrate [bit/s] (overrides bus.bitrate)")
    p.add_argument("--bus-option", action="append", default=[], type=key_value,
                   metavar="KEY=VALUE",
                   help="python-can interface option, repeatable (adds to or overrides"
                        " bus.options), e.g. port=17500 for the zenoh interface")
    p.add_argument(
        "--record",
        metavar="FILE",
        type=OutputFile(*CAN_LOG_SUFFIXES),
        help="record every received and sent frame as it goes (format by suffix: "
        + ", ".join(CAN_LOG_SUFFIXES) + "; .log = candump; .mf4 ASAM MDF4 with the mf4 extra, "
        "complete once the run ends)",
    )
    p.add_argument("--max-ticks", type=positive_int, help="stop after this many ticks (testing)")
    add_telemetry_arguments(p)
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")


def compiled_modules_running() -> list[str]:
    """The hot-path modules that run compiled in this process (imported here, at start-up)."""
    from controller._compiled import compiled_modules, hot_path_is_compiled

    return compiled_modules() if hot_path_is_compiled() else []


def _run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    settings, telemetry_port = telemetry_settings(
        load_settings(args.config), args.telemetry, args.telemetry_port)
    for warning in apply_realtime(
        settings.loop.sched_fifo_priority, settings.loop.lock_memory, settings.loop.cpu_affinity
    ):
        print(f"powerctl: warning: {warning}", file=sys.stderr)
    factory = bus_factory(
        settings.bus, interface=args.interface, channel=args.channel, bitrate=args.bitrate,
        **dict(args.bus_option),
    )
    try:
        bus_io = BusIO(factory, settings.bus.reopen_delay_s, settings.bus.max_frames_per_tick,
                       settings.bus.stall_after_s)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        iface = args.interface or settings.bus.interface
        chan = args.channel or settings.bus.channel
        print(f"powerctl: error: cannot open CAN bus {iface}:{chan}: {one_line(exc)}",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    rec_path = args.record or (
        settings.resolve(settings.recording.path) if settings.recording.enabled else None
    )
    try:
        recorder = (
            FrameRecorder(
                rec_path, settings.recording.flush_interval_s, settings.recording.rotate_max_bytes
            )
            if rec_path
            else None
        )
    except (OSError, ValueError, ImportError) as exc:
        bus_io.shutdown()
        print(f"powerctl: error: cannot record to {rec_path}: {one_line(exc)} (expected a"
              f" writable file ending in {', '.join(CAN_LOG_SUFFIXES)})", file=sys.stderr)
        return EXIT_BAD_INPUT
    stop = threading.Event()  # SIGTERM while the models load: stop at once, with the last frame

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    boot = read_boot_frame(settings)
    if boot is not None:  # a safe frame now, before the models are imported and built
        bus_io.send(boot)
        if recorder is not None:
            recorder.record(boot, False)
    compiled = compiled_modules_running()
    logging.getLogger("powerctl").info(
        "hot path: %s", f"compiled with mypyc ({len(compiled)} modules)" if compiled
        else "pure Python (make compile builds the compiled hot path)")
    try:
        service = ControllerService(settings, bus_io, recorder=recorder,
                                    notifier=SystemdNotifier(), telemetry_port=telemetry_port,
                                    stop_event=stop)
    except BaseException:  # a model that cannot be built (a one-line error): close what is open
        bus_io.shutdown()
        if recorder is not None:
            recorder.close()
        raise
    if boot is None:
        write_boot_frame(settings)  # for the next start
    return service.run(args.max_ticks)


COMMAND = Command(
    help="run the controller on a CAN bus (the vehicle service)",
    description=(
        "Run the power-management controller: read BMS/inverter frames, estimate SoC and motor "
        "temperatures, publish current and power limits every tick. SIGTERM/SIGINT sends a last "
        "frame with Status=FAULT and exits 0."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
