"""python-can's lifecycle on the zenoh bus: a dropped bus is collected and cleaned up, ``channel``
is kept as given, ``fd=False`` refuses FD frames, ``_detect_available_configs`` lists the open
channels, the options are one typed object, and ``can.viewer -i zenoh`` runs (``can.logger`` and
``can.player``: ``tests/test_zenoh_bus.py``, ``tests/test_zenoh_sil.py``)."""

from __future__ import annotations

import gc
import os
import pty
import select
import signal
import subprocess
import sys
import threading
import time
import uuid
import weakref

import can
import pytest

from controller.transport.zenoh_bus import ZenohBus
from controller.transport.zenoh_options import ZenohBusOptions
from controller.transport.zenoh_session import ZenohConfigError
from tests.zenoh_rig import free_port, open_bus

pytest_plugins = ("tests.zenoh_fixtures",)  # the port and buses fixtures

pytestmark = pytest.mark.timeout(120)


def test_a_dropped_bus_is_collected_and_releases_its_session_and_port(
    port: int, caplog: pytest.LogCaptureFixture
) -> None:
    threads_before = {t.ident for t in threading.enumerate()}
    bus = can.Bus(interface="zenoh", channel="gc", port=port, ignore_config=True)
    assert isinstance(bus, ZenohBus) and bus.is_hub
    bus.send(can.Message(arbitration_id=1, data=b"\x01"))
    ref = weakref.ref(bus)
    del bus
    gc.collect()
    assert ref() is None  # nothing (no Zenoh callback, no thread) kept it alive
    assert any("not properly shut down" in r.getMessage() for r in caplog.records)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        leftover = [t for t in threading.enumerate()
                    if t.ident not in threads_before and t.name.startswith("zenoh-can-gc")]
        if not leftover:
            break
        time.sleep(0.05)
    assert not leftover, leftover
    again = can.Bus(interface="zenoh", channel="gc", port=port, ignore_config=True)
    try:
        assert isinstance(again, ZenohBus) and again.is_hub  # the hub port was released
    finally:
        again.shutdown()


def test_channel_is_kept_as_given(buses: list[can.BusABC], port: int) -> None:
    a = open_bus(buses, channel=0, port=port)
    b = open_bus(buses, channel=0, port=port)
    assert a.channel == 0 and a.channel_info.endswith(f"tcp/127.0.0.1:{port} (hub)")
    a.send(can.Message(arbitration_id=0x10, data=b"\x01"))
    msg = b.recv(2.0)
    assert msg is not None and msg.channel == 0
    named = open_bus(buses, channel="vehicle-x", port=port)
    assert named.channel == "vehicle-x"


def test_fd_frames_need_an_fd_bus(buses: list[can.BusABC], port: int) -> None:
    classic = open_bus(buses, channel="fd", port=port)
    fd_bus = open_bus(buses, channel="fd", port=port, fd=True)
    frame = can.Message(arbitration_id=0x10, data=bytes(12), is_fd=True)
    with pytest.raises(can.CanOperationError, match="CAN FD frame on a classic bus"):
        classic.send(frame)
    assert classic.protocol is can.CanProtocol.CAN_20
    assert fd_bus.protocol is can.CanProtocol.CAN_FD
    fd_bus.send(frame)
    got = classic.recv(2.0)  # a classic bus still receives what an FD node sends
    assert got is not None and got.is_fd and len(got.data) == 12


def test_detect_available_configs_lists_the_open_channels(buses: list[can.BusABC]) -> None:
    channel = f"detect-{uuid.uuid4().hex[:8]}"
    open_bus(buses, channel=channel)  # default port: found through the machine's hub as well
    open_bus(buses, channel="private", port=free_port())
    found = can.detect_available_configs(interfaces=["zenoh"])
    channels = {c["channel"] for c in found}
    assert {channel, "private"} <= channels
    assert all(c["interface"] == "zenoh" for c in found)


def test_options_are_one_typed_object(port: int) -> None:
    opts, rest = ZenohBusOptions.split_kwargs(
        {"rx_queue_size": "7", "receive_own_messages": "true", "port": str(port),
         "shutdown_flush_s": "0.5", "bitrate": 500000}
    )
    assert opts.rx_queue_size == 7 and opts.receive_own_messages is True
    assert opts.link.port == port and opts.shutdown_flush_s == 0.5
    assert rest == {"bitrate": 500000}  # left for python-can's BusABC
    bus = ZenohBus("typed", options=opts)
    try:
        assert bus.options is opts and bus.rx_queue_size == 7
    finally:
        bus.shutdown()
    for bad, match in (({"tx_queue_size": "0"}, "tx_queue_size"),
                       ({"rx_queue_size": "1.5"}, "expected an integer"),
                       ({"congestion_control": "maybe"}, "congestion_control")):
        with pytest.raises(ZenohConfigError, match=match):
            ZenohBusOptions.split_kwargs(bad)


def test_python_can_viewer_runs_on_zenoh(buses: list[can.BusABC], port: int) -> None:
    """``python -m can.viewer -i zenoh`` (curses, on a pseudo-terminal) shows what is sent."""
    channel = f"view-{uuid.uuid4().hex[:6]}"
    master, slave = pty.openpty()
    env = {**os.environ, "TERM": "xterm", "LINES": "40", "COLUMNS": "120"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "can.viewer", "-i", "zenoh", "-c", channel,
         "--bus-kwargs", f"port={port}"],
        stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True,
    )
    os.close(slave)
    screen = b""
    try:
        tx = None
        deadline = time.monotonic() + 30.0
        # until the whole row is on the screen (the terminal may get it in more than one read)
        while time.monotonic() < deadline and not (b"123" in screen and b"CA FE" in screen.upper()):
            if tx is None and proc.poll() is None:
                try:
                    tx = open_bus(buses, channel=channel, port=port)
                except can.CanInitializationError:
                    time.sleep(0.1)
            if tx is not None and tx.peer_count() > 0:
                tx.send(can.Message(arbitration_id=0x123, data=b"\xca\xfe", is_extended_id=False))
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    screen += os.read(master, 65536)
                except OSError:
                    break
        assert proc.poll() is None, screen[-2000:]
        assert b"123" in screen and b"CA FE" in screen.upper(), screen[-2000:]
        os.write(master, b"q")
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        os.close(master)
