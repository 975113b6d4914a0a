"""CAN bus I/O that never blocks the loop and never lets a bus problem stop it.

Receive drains what is queued (``recv(timeout=0)``) up to a per-tick cap. Error frames and receive
errors are counted; when the bus reports bus-off or fails, it is shut down and reopened after
``reopen_delay_s``. A send never waits (``send(msg, timeout=0)``): one that fails is counted, never
fatal. A send refused because the transmit queue stayed full (the interface raises an error that is
also a ``TimeoutError``, as the ``zenoh`` interface does when a peer stops reading) counts as a
*stall*; sends stalled without a success in between for ``stall_after_s`` make ``tx_stalled`` true
until a send goes through again.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from controller.config.settings import BusSettings

log = logging.getLogger(__name__)

#: SocketCAN error-frame class bit for bus-off (linux/can/error.h CAN_ERR_BUSOFF).
CAN_ERR_BUSOFF = 0x00000040


@dataclass
class BusCounters:
    """Bus health (monotonic counts)."""

    received: int = 0
    error_frames: int = 0
    receive_errors: int = 0
    bus_off: int = 0
    sent: int = 0
    send_failures: int = 0
    reopens: int = 0
    reopen_failures: int = 0
    drain_capped: int = 0
    send_stalls: int = 0
    tx_stalled_episodes: int = 0


BusFactory = Callable[[], can.BusABC]


def bus_factory(settings: BusSettings, **overrides: Any) -> BusFactory:
    """A factory opening ``can.Bus`` from settings (``ignore_config=True``: no ~/.canrc)."""
    kwargs: dict[str, Any] = {
        "interface": settings.interface,
        "channel": settings.channel,
        "bitrate": settings.bitrate,
        **settings.options,
    }
    kwargs.update({k: v for k, v in overrides.items() if v is not None})

    def open_bus() -> can.BusABC:
        return can.Bus(ignore_config=True, **kwargs)

    return open_bus


class BusIO:
    """Owns one python-can bus: drain, send, count, and reopen after failures."""

    def __init__(
        self,
        open_bus: BusFactory,
        reopen_delay_s: float = 0.5,
        max_frames_per_tick: int = 256,
        stall_after_s: float = 0.1,
    ) -> None:
        self._open_bus = open_bus
        self.reopen_delay_s = reopen_delay_s
        self.max_frames_per_tick = max_frames_per_tick
        self.stall_after_s = stall_after_s
        self.counters = BusCounters()
        self.bus: can.BusABC | None = open_bus()
        self._down_since_s: float | None = None
        self._now_s = 0.0
        self._stalled_since_s: float | None = None
        self.tx_stalled = False

    @property
    def is_up(self) -> bool:
        """Whether a bus is open."""
        return self.bus is not None

    def drain(self, now_s: float, on_frame: Callable[[can.Message], None]) -> int:
        """Hand every queued frame to ``on_frame`` (up to the cap); return how many."""
        self._now_s = now_s
        bus = self.bus
        if bus is None:
            self._maybe_reopen(now_s)
            return 0
        n = 0
        counters = self.counters
        try:
            while n < self.max_frames_per_tick:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                n += 1
                if msg.is_error_frame:
                    counters.error_frames += 1
                    if msg.arbitration_id & CAN_ERR_BUSOFF:
                        counters.bus_off += 1
                        self._fail(now_s)
                        return n
                    continue
                counters.received += 1
                on_frame(msg)
            else:
                counters.drain_capped += 1
        except (can.CanError, OSError):
            counters.receive_errors += 1
            self._fail(now_s)
        return n

    def send(self, msg: can.Message) -> bool:
        """Send one frame without blocking; count and swallow failures."""
        bus = self.bus
        if bus is None:
            self.counters.send_failures += 1
            return False
        try:
            bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as exc:
            self.counters.send_failures += 1
            if isinstance(exc, TimeoutError):
                self._stalled(self._now_s)
            return False
        self.counters.sent += 1
        self._stalled_since_s = None
        self.tx_stalled = False
        return True

    def _stalled(self, now_s: float) -> None:
        """A send refused for a full transmit queue at ``now_s`` (the last drain's time)."""
        self.counters.send_stalls += 1
        since = self._stalled_since_s
        if since is None:
            self._stalled_since_s = now_s
        elif not self.tx_stalled and now_s - since >= self.stall_after_s:
            self.tx_stalled = True
            self.counters.tx_stalled_episodes += 1

    def _fail(self, now_s: float) -> None:
        self._shutdown_bus()
        self._down_since_s = now_s

    def _maybe_reopen(self, now_s: float) -> None:
        if self._down_since_s is None or now_s - self._down_since_s < self.reopen_delay_s:
            return
        try:
            self.bus = self._open_bus()
        except (can.CanError, OSError, ValueError):
            self.counters.reopen_failures += 1
            self._down_since_s = now_s
            return
        self.counters.reopens += 1
        self._down_since_s = None

    def _shutdown_bus(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # a failing bus may fail to close as well
                log.debug("bus shutdown failed", exc_info=True)

    def shutdown(self) -> None:
        """Close the bus."""
        self._shutdown_bus()
