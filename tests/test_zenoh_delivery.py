"""No silent loss on the zenoh bus: a frame sent right after ``can.Bus(...)`` returns arrives,
a 300,000-frame flood arrives whole at a reader that keeps up, and at one that falls behind every
frame is received, dropped (counted) or lost (counted) — before and after the sender's
``shutdown()``; a shutdown that cannot deliver warns and counts, and the receiver counts the gap.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

from controller.transport.zenoh_bus import ZenohBus
from tests.zenoh_rig import free_port

pytestmark = pytest.mark.timeout(300)

FLOOD_FRAMES = 300_000


@pytest.fixture
def bus_factory() -> Iterator[Any]:
    """Opens zenoh buses on a private port; shuts down whatever the test left open."""
    port = free_port()
    opened: list[ZenohBus] = []

    def open_bus(channel: str, **kwargs: Any) -> ZenohBus:
        bus = can.Bus(interface="zenoh", channel=channel, port=port, ignore_config=True, **kwargs)
        assert isinstance(bus, ZenohBus)
        opened.append(bus)
        return bus

    yield open_bus
    for bus in opened:
        bus.shutdown()


def _frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x200, data=i.to_bytes(4, "little"), is_extended_id=False)


def test_a_frame_sent_right_after_open_reaches_every_open_bus(bus_factory: Any) -> None:
    for round_ in range(30):
        channel = f"first-{round_}"
        a = bus_factory(channel)
        b = bus_factory(channel)
        b.send(_frame(1))
        a.send(_frame(2))
        got_a, got_b = a.recv(2.0), b.recv(2.0)
        assert got_a is not None and bytes(got_a.data) == _frame(1).data, f"round {round_}"
        assert got_b is not None and bytes(got_b.data) == _frame(2).data, f"round {round_}"
        c = bus_factory(channel)
        c.send(_frame(3))
        for bus in (a, b):
            got = bus.recv(2.0)
            assert got is not None and bytes(got.data) == _frame(3).data, f"round {round_}"
        for bus in (a, b, c):
            assert bus.lost_frames == 0 and bus.dropped_frames == 0
            bus.shutdown()


def test_sends_with_and_without_a_timeout_arrive_in_order(bus_factory: Any) -> None:
    # send(msg) puts directly while nothing is queued; send(msg, timeout) goes through the
    # transmit queue: mixed, the frames of one sender still arrive in the order sent.
    rx = bus_factory("mixed", rx_queue_size=20_000)
    tx = bus_factory("mixed")
    count = 10_000
    for i in range(count):
        tx.send(_frame(i), timeout=None if i % 3 else 5.0)
    got: list[int] = []
    while len(got) < count:
        msg = rx.recv(5.0)
        assert msg is not None, f"{len(got)} of {count} arrived"
        got.append(int.from_bytes(msg.data, "little"))
    assert got == list(range(count))
    assert rx.lost_frames == 0 and rx.dropped_frames == 0


class _Reader(threading.Thread):
    """Reads a bus until ``stop`` is set and nothing came for a while; optionally slow at first."""

    def __init__(self, bus: ZenohBus, slow_for_s: float = 0.0) -> None:
        super().__init__(daemon=True)
        self.bus = bus
        self.slow_for_s = slow_for_s
        self.read = 0
        self.stop = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        idle_since = None
        while True:
            if self.slow_for_s and time.monotonic() - t0 < self.slow_for_s and self.read % 50 == 0:
                time.sleep(0.005)  # falls behind the sender for a while
            msg = self.bus.recv(0.2)
            if msg is not None:
                self.read += 1
                idle_since = None
                continue
            if self.stop.is_set():
                idle_since = idle_since or time.monotonic()
                if time.monotonic() - idle_since > 1.0:
                    return


def _flood(tx: ZenohBus, n: int, timeout: float | None = None) -> None:
    for i in range(n):
        tx.send(_frame(i), timeout=timeout)


def _accounted(rx: ZenohBus, reader: _Reader) -> int:
    """Frames of the flood the receiver can account for (read, dropped or lost)."""
    return reader.read + rx.dropped_frames + rx.lost_frames


def test_flood_reaches_a_reader_that_keeps_up_whole(bus_factory: Any) -> None:
    rx = bus_factory("flood")
    tx = bus_factory("flood")
    reader = _Reader(rx)
    reader.start()
    _flood(tx, FLOOD_FRAMES)
    tx.shutdown()  # delivers what is still queued before it returns
    assert tx.unconfirmed_frames == 0
    reader.stop.set()
    reader.join(120.0)
    assert reader.read == FLOOD_FRAMES
    assert rx.received_frames == FLOOD_FRAMES
    assert rx.dropped_frames == 0 and rx.lost_frames == 0 and rx.malformed_frames == 0


def test_flood_to_a_slow_reader_is_all_accounted_for(bus_factory: Any) -> None:
    rx = bus_factory("slow", rx_queue_size=2000)
    tx = bus_factory("slow")
    reader = _Reader(rx, slow_for_s=3.0)
    reader.start()
    _flood(tx, FLOOD_FRAMES)
    assert tx.flush(60.0)  # before shutdown: every frame is in the receiver (or counted)
    deadline = time.monotonic() + 60.0
    while rx.received_frames - rx.dropped_frames > reader.read and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _accounted(rx, reader) == FLOOD_FRAMES
    assert rx.dropped_frames > 0  # it did fall behind: the bounded queue overflowed, counted
    tx.shutdown()
    reader.stop.set()
    reader.join(120.0)
    assert tx.unconfirmed_frames == 0
    assert _accounted(rx, reader) == FLOOD_FRAMES  # and after shutdown
    assert rx.lost_frames == 0


def test_a_shutdown_that_cannot_deliver_warns_and_the_receiver_counts_the_gap(
    bus_factory: Any, caplog: pytest.LogCaptureFixture
) -> None:
    rx = bus_factory("cut", rx_queue_size=FLOOD_FRAMES)
    tx = bus_factory("cut", shutdown_flush_s=0, tx_queue_size=FLOOD_FRAMES)
    reader = _Reader(rx)
    reader.start()
    sent = 100_000
    # With a timeout every frame goes through the transmit queue (send(msg) without one puts
    # it directly while nothing is queued): frames are still queued when shutdown() comes.
    _flood(tx, sent, timeout=60.0)
    with caplog.at_level(logging.WARNING, logger="controller.transport.zenoh_bus"):
        tx.shutdown()  # no time to deliver: what is queued is discarded, and said so
    assert tx.unconfirmed_frames > 0
    assert any("not confirmed delivered" in r.getMessage() for r in caplog.records)
    reader.stop.set()
    reader.join(120.0)
    assert rx.lost_frames > 0
    assert _accounted(rx, reader) == sent
    assert tx.unconfirmed_frames >= rx.lost_frames
