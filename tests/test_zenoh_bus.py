"""The python-can ``zenoh`` interface: wire format, in-process and multi-process exchange, hub
takeover, python-can's logger, and the same multi-process run on vcan where the kernel has CAN.

Every test binds loopback only and uses its own free port (except the one default-port test, which
uses a unique channel name); every wait has an explicit short bound.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import pytest

from controller.errors import ConfigError
from controller.transport import wire
from controller.transport.zenoh_bus import ZenohBus, channel_key
from controller.transport.zenoh_session import (
    ZenohConfigError,
    ZenohOptions,
    config_value,
    explicit_config,
    hub_config,
)
from tests.telemetry_rig import listening_sockets_of_this_process
from tests.zenoh_rig import free_port, open_bus

pytest_plugins = ("tests.zenoh_fixtures",)  # the port and buses fixtures

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable

pytestmark = pytest.mark.timeout(60)  # each test; the multi-process ones allow 150 s


def recv_all(bus: can.BusABC, count: int, timeout_s: float = 5.0) -> list[can.Message]:
    """Up to ``count`` frames, waiting at most ``timeout_s`` in total."""
    out: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < count:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        msg = bus.recv(remaining)
        if msg is not None:
            out.append(msg)
    return out


def wait_until(predicate: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


# ---------------------------------------------------------------------------------- wire format


def _frames() -> list[can.Message]:
    frames = [
        can.Message(
            arbitration_id=0x7FF if n % 2 else 0x100 + n, data=bytes(range(n)), is_extended_id=False
        )
        for n in range(9)
    ]
    frames += [
        can.Message(arbitration_id=0x1806E5F4, data=b"\x01\x02\x03", is_extended_id=True),
        can.Message(arbitration_id=0x1FFFFFFF, data=b"", is_extended_id=True),
        can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=6, is_extended_id=False),
        can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)),  # bus-off class
        can.Message(
            arbitration_id=0x1ABCDE,
            data=bytes(range(64)),
            is_fd=True,
            bitrate_switch=True,
            error_state_indicator=True,
        ),
        can.Message(arbitration_id=0x50, data=bytes(12), is_fd=True, is_extended_id=False),
    ]
    return frames


@pytest.mark.parametrize("msg", _frames(), ids=lambda m: f"{m.arbitration_id:x}-{m.dlc}")
def test_wire_round_trip_keeps_every_field(msg: can.Message) -> None:
    payload = wire.encode_frame(msg, 1234.5678, 0xDEADBEEF01, 2**32 + 7)
    assert len(payload) == wire.HEADER_SIZE + len(msg.data)
    frame = wire.decode_frame(payload, "vehicle")
    got = frame.message
    assert (frame.sender_id, frame.sequence) == (0xDEADBEEF01, 7)
    assert got.timestamp == 1234.5678
    assert got.channel == "vehicle" and got.is_rx
    for attr in (
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_error_frame",
        "dlc",
        "is_fd",
        "bitrate_switch",
        "error_state_indicator",
    ):
        assert getattr(got, attr) == getattr(msg, attr), attr
    assert bytes(got.data) == bytes(msg.data)


def test_wire_rejects_foreign_and_oversized_frames() -> None:
    good = wire.encode_frame(can.Message(arbitration_id=1, data=b"\x01"), 1.0, 1, 0)
    with pytest.raises(wire.WireFormatError, match="version"):
        wire.decode_frame(bytes([2]) + good[1:])
    with pytest.raises(wire.WireFormatError, match="shorter"):
        wire.decode_frame(good[: wire.HEADER_SIZE - 1])
    with pytest.raises(wire.WireFormatError, match="reserved"):
        wire.decode_frame(good[:1] + bytes([0x40]) + good[2:])
    with pytest.raises(wire.WireFormatError, match="data is 9"):
        wire.decode_frame(good + bytes(8))
    with pytest.raises(wire.WireFormatError, match="at most 8"):
        wire.encode_frame(can.Message(data=bytes(12), check=False), 1.0, 1, 0)
    assert wire.WIRE_VERSION == good[0] == 1


# ---------------------------------------------------------------------------------- options


def test_bad_options_raise_one_line_config_errors(port: int, tmp_path: Path) -> None:
    cases: list[tuple[dict[str, Any], str]] = [
        ({"mode": "peer"}, "mode: needs listen"),
        ({"mode": "bogus", "connect": "tcp/127.0.0.1:1"}, "mode: expected one of"),
        ({"connect": ["127.0.0.1:7447"]}, "is not an endpoint"),
        ({"router": "localhost"}, "router"),
        ({"zenoh_config": str(tmp_path / "missing.json5")}, "no such file"),
        ({"channel": "a/*"}, "wildcards"),
        ({"congestion_control": "maybe"}, "congestion_control"),
        ({"receive_own_messages": "perhaps"}, "receive_own_messages"),
        ({"rx_queue_size": 0}, "rx_queue_size"),
    ]
    for kwargs, text in cases:
        kwargs = {"channel": "opts", "port": port, **kwargs}
        with pytest.raises(ZenohConfigError, match=text) as info:
            can.Bus(interface="zenoh", ignore_config=True, **kwargs)
        assert isinstance(info.value, ConfigError)
        assert isinstance(info.value, can.CanInitializationError)
        assert "\n" not in str(info.value)


def test_options_from_strings_like_python_can_config() -> None:
    opts = ZenohOptions.from_kwargs(
        port="17600", connect="tcp/127.0.0.1:1, tcp/127.0.0.1:2", mode="peer", open_timeout_s="2"
    )
    assert opts.port == 17600 and opts.connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert not opts.auto and opts.open_timeout_s == 2.0
    assert ZenohOptions.from_kwargs().auto
    assert channel_key("powerctl/can/", "vehicle") == "powerctl/can/vehicle"


def test_options_from_python_can_environment_config(
    monkeypatch: pytest.MonkeyPatch, port: int
) -> None:
    # python-can reads CAN_INTERFACE / CAN_CHANNEL / CAN_CONFIG (JSON) when ignore_config is off.
    monkeypatch.setenv("CAN_INTERFACE", "zenoh")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    config = {"port": str(port), "receive_own_messages": "true", "rx_queue_size": "7"}
    monkeypatch.setenv("CAN_CONFIG", json.dumps(config))
    bus = can.Bus()
    try:
        assert isinstance(bus, ZenohBus)
        assert f"powerctl/can/envchan via auto tcp/127.0.0.1:{port}" in bus.channel_info
        assert bus.receive_own_messages and bus.rx_queue_size == 7
    finally:
        bus.shutdown()


def test_session_configs_are_loopback_only_with_scouting_off(tmp_path: Path) -> None:
    hub = hub_config(17447)
    (endpoint,) = config_value(hub, "listen/endpoints")
    assert endpoint.split("#")[0] == "tcp/127.0.0.1:17447"  # plus bounded socket buffers
    peer = explicit_config(ZenohOptions.from_kwargs(connect=["tcp/127.0.0.1:9"]))
    assert config_value(peer, "mode") == "peer"
    assert config_value(peer, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    for cfg in (hub, peer):
        assert config_value(cfg, "scouting/multicast/enabled") is False
        assert config_value(cfg, "scouting/gossip/enabled") is False
    client = explicit_config(ZenohOptions.from_kwargs(router="tcp/127.0.0.1:9"))
    assert config_value(client, "mode") == "client"
    assert config_value(client, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    # A config file that says otherwise is honoured.
    path = tmp_path / "z.json5"
    path.write_text(
        '{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:4242"] },'
        " scouting: { multicast: { enabled: true } } }"
    )
    from_file = explicit_config(ZenohOptions.from_kwargs(zenoh_config=str(path)))
    assert config_value(from_file, "listen/endpoints") == ["tcp/127.0.0.1:4242"]
    assert config_value(from_file, "scouting/multicast/enabled") is True
    assert config_value(from_file, "scouting/gossip/enabled") is False


def test_listeners_bind_loopback_only(buses: list[can.BusABC], port: int) -> None:
    before = set(listening_sockets_of_this_process())  # other tests' leftovers are not ours
    hub = open_bus(buses, channel="lo", port=port)
    peer = open_bus(buses, channel="lo", connect=[f"tcp/127.0.0.1:{port}"], mode="peer")
    assert hub.is_hub and not peer.is_hub
    ours = set(listening_sockets_of_this_process()) - before
    assert any(p == port for _, p in ours)
    assert len(ours) == 2, ours  # the hub's fixed port and the explicit peer's ephemeral one
    # 127.0.0.1 in /proc/net/tcp is "0100007F"; anything else would be a non-loopback bind.
    assert all(addr == "0100007F" for addr, _ in ours), ours


# ---------------------------------------------------------------------------------- in process


def test_two_buses_exchange_frames_intact(buses: list[can.BusABC], port: int) -> None:
    a = open_bus(buses, channel="pair", port=port, fd=True)
    b = open_bus(buses, channel="pair", port=port, fd=True)
    assert a.is_hub and not b.is_hub
    assert a.wait_for_peers(5.0) and b.wait_for_peers(5.0)
    sent = []
    t_before = time.time()
    for n in range(9):
        for ext in (False, True):
            arb = (0x18FF0000 + n) if ext else (0x700 + n)
            msg = can.Message(arbitration_id=arb, is_extended_id=ext, data=bytes(range(n, 2 * n)))
            a.send(msg)
            sent.append(msg)
    for msg in (
        can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x1ABC, data=bytes(range(64)), is_fd=True, bitrate_switch=True),
    ):
        a.send(msg)
        sent.append(msg)
    b.send(can.Message(arbitration_id=0x1, data=b"\xaa"))
    got = recv_all(b, len(sent))
    t_after = time.time()
    assert len(got) == len(sent)
    for s, r in zip(sent, got, strict=True):
        assert r.arbitration_id == s.arbitration_id and r.is_extended_id == s.is_extended_id
        assert r.dlc == s.dlc and bytes(r.data) == bytes(s.data)
        assert (r.is_remote_frame, r.is_fd, r.bitrate_switch) == (
            s.is_remote_frame,
            s.is_fd,
            s.bitrate_switch,
        )
        assert r.is_rx and r.channel == "pair"
        assert t_before - 0.001 <= r.timestamp <= t_after
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps)
    back = recv_all(a, 1)
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(0x1, b"\xaa")]
    assert b.lost_frames == 0 and b.dropped_frames == 0 and b.malformed_frames == 0


def test_channels_are_isolated_and_filters_apply(buses: list[can.BusABC], port: int) -> None:
    a = open_bus(buses, channel="one", port=port)
    other = open_bus(buses, channel="two", port=port)
    filtered = open_bus(
        buses,
        channel="one",
        port=port,
        can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}],
    )
    assert a.wait_for_peers(5.0)
    for arb in (0x100, 0x101, 0x100):
        a.send(can.Message(arbitration_id=arb, is_extended_id=False, data=b"\x01"))
    assert [m.arbitration_id for m in recv_all(filtered, 3, timeout_s=1.0)] == [0x100, 0x100]
    assert other.recv(0.2) is None


def test_own_frames_suppressed_unless_asked(buses: list[can.BusABC], port: int) -> None:
    quiet = open_bus(buses, channel="own", port=port)
    echo = open_bus(buses, channel="own", port=port, receive_own_messages=True)
    assert quiet.wait_for_peers(5.0)
    quiet.send(can.Message(arbitration_id=0x10, data=b"q"))
    echo.send(can.Message(arbitration_id=0x20, data=b"e"))
    echoed = recv_all(echo, 2, timeout_s=2.0)
    assert sorted((m.arbitration_id, m.is_rx) for m in echoed) == [(0x10, True), (0x20, False)]
    assert [m.arbitration_id for m in recv_all(quiet, 1, timeout_s=2.0)] == [0x20]
    assert quiet.recv(0.3) is None  # its own 0x10 never comes back
    assert echo.recv(0.1) is None  # and each frame arrives once


def test_receive_queue_is_bounded_and_counts_drops(buses: list[can.BusABC], port: int) -> None:
    tx = open_bus(buses, channel="q", port=port)
    rx = open_bus(buses, channel="q", port=port, rx_queue_size=10)
    assert tx.wait_for_peers(5.0)
    for i in range(50):
        tx.send(can.Message(arbitration_id=0x5, data=i.to_bytes(2, "little")))
    assert wait_until(lambda: rx.received_frames == 50, 5.0), (rx.received_frames, rx.lost_frames)
    got = recv_all(rx, 50, timeout_s=0.3)
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(40, 50))
    assert rx.dropped_frames == 40 and rx.lost_frames == 0


def test_shutdown_releases_the_port_and_wakes_readers(port: int) -> None:
    first = ZenohBus(channel="sd", port=port)
    assert first.is_hub
    woke: list[BaseException] = []

    def reader() -> None:
        try:
            first.recv(10.0)
        except can.CanOperationError as exc:
            woke.append(exc)

    thread = threading.Thread(target=reader)
    thread.start()
    time.sleep(0.1)
    first.shutdown()
    thread.join(2.0)
    assert not thread.is_alive() and woke
    first.shutdown()  # idempotent
    with pytest.raises(can.CanOperationError):
        first.send(can.Message(arbitration_id=1))
    again = ZenohBus(channel="sd", port=port)
    try:
        assert again.is_hub
    finally:
        again.shutdown()


def test_hub_taken_over_when_its_holder_leaves(buses: list[can.BusABC], port: int) -> None:
    holder = ZenohBus(channel="fo", port=port)
    b = open_bus(buses, channel="fo", port=port)
    c = open_bus(buses, channel="fo", port=port)
    assert holder.is_hub
    holder.shutdown()
    assert wait_until(lambda: b.is_hub or c.is_hub, 5.0)
    assert not (b.is_hub and c.is_hub)
    assert wait_until(b.has_subscribers, 5.0) and wait_until(c.has_subscribers, 5.0)
    b.send(can.Message(arbitration_id=0x42, data=b"after"))
    assert [bytes(m.data) for m in recv_all(c, 1, timeout_s=3.0)] == [b"after"]
    assert b.hub_takeovers + c.hub_takeovers == 1


def test_explicit_peer_and_router_endpoints(buses: list[can.BusABC], port: int) -> None:
    listener = open_bus(buses, channel="ex", mode="router", listen=[f"tcp/127.0.0.1:{port}"])
    peer = open_bus(buses, channel="ex", connect=[f"tcp/127.0.0.1:{port}"])
    client = open_bus(buses, channel="ex", router=f"tcp/127.0.0.1:{port}")
    assert "explicit" in listener.channel_info and not listener.is_hub
    assert peer.wait_for_peers(5.0, count=2) and client.wait_for_peers(5.0, count=2)
    peer.send(can.Message(arbitration_id=0x77, data=b"p"))
    for bus in (listener, client):
        assert [bytes(m.data) for m in recv_all(bus, 1, timeout_s=3.0)] == [b"p"]


def test_default_settings_meet_on_the_default_port(buses: list[can.BusABC]) -> None:
    channel = f"test-{uuid.uuid4().hex[:12]}"
    a = open_bus(buses, channel=channel)
    b = open_bus(buses, channel=channel)
    assert "tcp/127.0.0.1:17447" in a.channel_info
    assert a.wait_for_peers(5.0)
    a.send(can.Message(arbitration_id=0x3, data=b"dflt"))
    assert [bytes(m.data) for m in recv_all(b, 1, timeout_s=3.0)] == [b"dflt"]


# ---------------------------------------------------------------------------------- processes

#: One script, three roles: a plant-like sender, a recording receiver, and the frame schedule.
PEER_SCRIPT = r"""
import json, sys, time
import can

IDS = [(0x6B0, False, 8), (0x6B1, False, 8), (0x6B2, False, 6), (0x1806E5F4, True, 8),
       (0x0A0, False, 8), (0x0A1, False, 4), (0x0A2, False, 0), (0x03B, False, 2),
       (0x18FF50E5, True, 7), (0x123, False, 1)]

def frame(i):
    arb, ext, dlc = IDS[i % len(IDS)]
    data = (i.to_bytes(4, "little") + bytes((i * 7 + k) & 0xFF for k in range(4)))[:dlc]
    return can.Message(arbitration_id=arb, is_extended_id=ext, data=data)

def record(m):
    return [m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data).hex()]

role, interface, channel, count, out = sys.argv[1:6]
count = int(count)
kwargs = json.loads(sys.argv[6]) if len(sys.argv) > 6 else {}
bus = can.Bus(interface=interface, channel=channel, ignore_config=True, **kwargs)
print("ready", flush=True)
try:
    if role == "send":
        sys.stdin.readline()  # "go" from the test
        if hasattr(bus, "wait_for_peers"):  # the receiver and can.logger
            assert bus.wait_for_peers(10.0, count=2), "receiver or logger not seen"
        per_tick = len(IDS)  # one frame of each id per 10 ms tick: 1000 frames/s
        t0 = time.monotonic()
        sent = []
        for i in range(count):
            if i % per_tick == 0:
                time.sleep(max(0.0, t0 + 0.01 * (i // per_tick) - time.monotonic()))
            msg = frame(i)
            bus.send(msg)
            sent.append(record(msg))
        json.dump({"records": sent, "elapsed_s": time.monotonic() - t0}, open(out, "w"))
    else:
        got, t_open, ts_ok, last_ts = [], time.time(), True, 0.0
        deadline = time.monotonic() + 60.0
        while len(got) < count and time.monotonic() < deadline:
            m = bus.recv(1.0)
            if m is None:
                continue
            ts_ok &= t_open - 60.0 <= m.timestamp <= time.time() + 0.01 and m.timestamp >= last_ts
            last_ts = m.timestamp
            got.append(record(m))
        stats = {k: getattr(bus, k, 0) for k in ("lost_frames", "dropped_frames")}
        json.dump({"records": got, "timestamps_ok": ts_ok, **stats}, open(out, "w"))
finally:
    bus.shutdown()
print("done", flush=True)
"""

FRAMES = 2000

BURST_SCRIPT = r"""
import sys, can
port, count = int(sys.argv[1]), int(sys.argv[2])
bus = can.Bus(interface="zenoh", channel="burst", port=port, ignore_config=True)
assert bus.wait_for_peers(10.0)
for i in range(count):
    bus.send(can.Message(arbitration_id=0x1, data=i.to_bytes(4, "little")))
bus.shutdown()  # at once: what is still queued must not be lost
"""


@pytest.mark.timeout(90)
def test_frames_sent_just_before_shutdown_arrive(buses: list[can.BusABC], port: int) -> None:
    # Without the shutdown flush a sender process exiting right after a burst lost ~10-40 %.
    count = 30000
    rx = open_bus(buses, channel="burst", port=port, rx_queue_size=count + 10)
    proc = subprocess.run(
        [PYTHON, "-c", BURST_SCRIPT, str(port), str(count)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert wait_until(lambda: rx.received_frames == count, 5.0), rx.received_frames
    got = recv_all(rx, count, timeout_s=5.0)
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(count))
    assert rx.lost_frames == 0 and rx.dropped_frames == 0


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        args,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )


def _expect_line(proc: subprocess.Popen[str], text: str, timeout_s: float) -> None:
    """Wait (bounded) for a stdout line starting with ``text``."""
    result: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(text):
                result.append(line)
                return

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    thread.join(timeout_s)
    if not result:
        proc.kill()
        _, err = proc.communicate(timeout=10)
        raise AssertionError(f"no {text!r} line from {proc.args!r} in {timeout_s} s: {err[-2000:]}")


def _log_records(path: Path) -> list[list[Any]]:
    return [
        [m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data).hex()]
        for m in can.LogReader(str(path))
    ]


def _run_three_processes(
    tmp_path: Path, interface: str, channel: str, bus_kwargs: dict[str, Any], sender_first: bool
) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    script = [PYTHON, "-c", PEER_SCRIPT]
    extra = [json.dumps(bus_kwargs)] if bus_kwargs else []
    sent_path, got_path = tmp_path / "sent.json", tmp_path / "got.json"
    log_path = tmp_path / "logger.log"
    logger_args = [PYTHON, "-m", "can.logger", "-i", interface, "-c", channel, "-f", str(log_path)]
    if bus_kwargs:
        logger_args += ["--bus-kwargs", *(f"{k}={v}" for k, v in bus_kwargs.items())]
    procs: list[subprocess.Popen[str]] = []
    try:
        sender_cmd = [*script, "send", interface, channel, str(FRAMES), str(sent_path), *extra]
        receiver_cmd = [*script, "receive", interface, channel, str(FRAMES), str(got_path), *extra]
        order = [sender_cmd, receiver_cmd] if sender_first else [receiver_cmd, sender_cmd]
        for cmd in order:
            procs.append(_spawn(cmd, env))
            _expect_line(procs[-1], "ready", 30.0)
        sender = procs[0] if sender_first else procs[1]
        receiver = procs[1] if sender_first else procs[0]
        logger = _spawn(logger_args, env)
        procs.append(logger)
        _expect_line(logger, "Connected to", 30.0)
        assert sender.stdin is not None
        sender.stdin.write("go\n")
        sender.stdin.flush()
        for proc in (sender, receiver):
            _, err = proc.communicate(timeout=60)
            assert proc.returncode == 0, err[-2000:]
        time.sleep(1.0)  # the logger drains what it has received
        logger.send_signal(signal.SIGINT)
        _, err = logger.communicate(timeout=30)
        assert logger.returncode in (0, -signal.SIGINT), err[-2000:]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=10)
    sent = json.loads(sent_path.read_text())
    got = json.loads(got_path.read_text())
    assert len(sent["records"]) == FRAMES
    assert got["records"] == sent["records"], "receiver lost, reordered or altered frames"
    assert got["timestamps_ok"]
    assert got["lost_frames"] == 0 and got["dropped_frames"] == 0
    assert _log_records(log_path) == sent["records"], "can.logger lost or altered frames"
    # At 1000 frames/s the run takes about FRAMES/1000 s; bound loosely (shared 2-core machine).
    assert sent["elapsed_s"] < FRAMES / 1000.0 * 3.0 + 2.0


@pytest.mark.timeout(150)
@pytest.mark.parametrize("sender_first", [False, True], ids=["receiver-first", "sender-first"])
def test_three_processes_over_zenoh_lose_no_frame(tmp_path: Path, sender_first: bool) -> None:
    channel = f"proc-{uuid.uuid4().hex[:8]}"
    _run_three_processes(tmp_path, "zenoh", channel, {"port": free_port()}, sender_first)


def _vcan_unavailable() -> str | None:
    """Why the socketcan/vcan run cannot happen here, or None when it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"kernel has no CAN support (CONFIG_CAN not set?): AF_CAN socket failed: {exc}"
    if not Path("/sys/class/net/vcan0").exists():
        return "kernel has CAN but vcan0 is not up; run deploy/vcan-up.sh first"
    return None


@pytest.mark.timeout(150)
def test_three_processes_over_vcan_lose_no_frame(tmp_path: Path) -> None:
    reason = _vcan_unavailable()
    if reason:
        pytest.skip(reason)
    _run_three_processes(tmp_path, "socketcan", "vcan0", {}, sender_first=False)


def test_port_held_by_another_program_fails_in_bounded_time(port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as squatter:
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        squatter.bind(("127.0.0.1", port))
        squatter.listen(4)
        t0 = time.monotonic()
        with pytest.raises(can.CanInitializationError, match=f"127.0.0.1:{port}"):
            ZenohBus(channel="squat", port=port, open_timeout_s=1.0)
        assert time.monotonic() - t0 < 6.0
