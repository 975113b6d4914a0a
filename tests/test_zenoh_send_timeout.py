"""``send(timeout)`` on the zenoh bus against a peer that stops reading, and the controller loop
running through such a stall (simulated clock): no send blocks a tick, the stall is counted, shows
in the telemetry and, once it persists, in ``Status``/``ActiveConstraint`` (``TX_STALLED``).

The stuck peer is a Zenoh router in another process whose subscriber callback stops returning
after ``STOP_AFTER`` frames; small socket buffers and Zenoh queues (loopback only) make the link
fill after about a thousand frames instead of megabytes.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from controller.config.settings import Settings
from controller.limits.reasons import Reason, Status
from controller.runtime.bus_io import BusIO
from controller.runtime.clock import SimulatedClock
from controller.service import ControllerService
from controller.telemetry.capture import StateCapture
from controller.telemetry.schema import state_document
from controller.transport.zenoh_bus import ZenohBus, ZenohSendTimeout
from sim_harness.frames import FrameFactory
from tests.zenoh_rig import free_port

pytestmark = pytest.mark.timeout(120)

STOP_AFTER = 300
_STUCK_PEER = """
import json, sys, time, zenoh
port, key, stop_after = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
cfg = zenoh.Config()
cfg.insert_json5("mode", '"router"')
cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}#so_rcvbuf=4096"]))
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("scouting/gossip/enabled", "false")
session = zenoh.open(cfg)
seen = [0]
def on_sample(sample):
    seen[0] += 1
    if seen[0] == stop_after:
        print("stopped", flush=True)
        time.sleep(600)  # stops reading: this link's receive task never returns
sub = session.declare_subscriber(key, on_sample)
print("ready", flush=True)
time.sleep(600)
"""


@pytest.fixture
def stuck_peer(tmp_path: Path) -> Iterator[dict[str, object]]:
    """Bus options reaching a peer that stops reading after ``STOP_AFTER`` frames."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-c", _STUCK_PEER, str(port), "powerctl/can/stall", str(STOP_AFTER)],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        small = tmp_path / "small-queues.json5"
        small.write_text(json.dumps(
            {"transport": {"link": {"tx": {"batch_size": 1024, "queue": {"size": {"data": 1}}}}}}
        ))
        yield {
            "interface": "zenoh", "channel": "stall", "ignore_config": True, "mode": "client",
            "connect": [f"tcp/127.0.0.1:{port}#so_sndbuf=4096"], "zenoh_config": str(small),
            "tx_queue_size": 32, "shutdown_flush_s": 0.5, "_proc": proc,
        }
    finally:
        proc.kill()
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()


def _open(options: dict[str, object]) -> ZenohBus:
    kwargs = {k: v for k, v in options.items() if not k.startswith("_")}
    bus = can.Bus(**kwargs)  # type: ignore[arg-type]
    assert isinstance(bus, ZenohBus)
    return bus


def _fill_until_refused(bus: ZenohBus, limit: int = 200_000) -> int:
    """Send with timeout=0 until the transmit queue stays full; return frames accepted."""
    msg = can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    accepted = refused_in_row = 0
    while accepted < limit:
        try:
            bus.send(msg, timeout=0)
            accepted += 1
            refused_in_row = 0
        except ZenohSendTimeout:
            refused_in_row += 1
            if refused_in_row >= 50:
                return accepted
            time.sleep(0.002)
    raise AssertionError(f"the link never filled after {accepted} frames")


def _first_refusal(bus: ZenohBus, msg: can.Message, timeout: float,
                   attempts: int = 200) -> tuple[Exception, float]:
    """Send ``msg`` with ``timeout`` until a send raises; the exception and how long that send
    waited [s]."""
    for _ in range(attempts):
        t0 = time.monotonic()
        try:
            bus.send(msg, timeout=timeout)
        except Exception as exc:  # the caller checks its type
            return exc, time.monotonic() - t0
    raise AssertionError(f"{attempts} sends with timeout={timeout} all found room")


def test_send_timeout_is_honoured_against_a_peer_that_stops_reading(
    stuck_peer: dict[str, object],
) -> None:
    bus = _open(stuck_peer)
    try:
        accepted = _fill_until_refused(bus)
        assert accepted >= STOP_AFTER
        msg = can.Message(arbitration_id=0x101, data=b"\x01", is_extended_id=False)
        before = bus.send_timeouts
        # The stuck peer's link may still take a frame now and then (its buffers drain into
        # the peer's own queue): a send that finds room succeeds, as it should; the first one
        # that finds none must raise once its timeout has passed.
        exc, waited_s = _first_refusal(bus, msg, timeout=0.2)
        assert isinstance(exc, can.CanOperationError), exc
        assert "timed out after 0.2 s" in str(exc)
        assert waited_s >= 0.2
        assert waited_s < 0.2 + 2.0  # loose: the VM stalls, but never the seconds a put blocks
        exc, _ = _first_refusal(bus, msg, timeout=0)
        assert isinstance(exc, TimeoutError)  # a stall is recognisable without knowing the bus
        assert bus.send_timeouts == before + 2

        # timeout=None blocks until there is room: still waiting while the peer is stuck...
        done = threading.Event()

        def blocking_send() -> None:
            with contextlib.suppress(can.CanOperationError):
                bus.send(msg)
            done.set()

        sender = threading.Thread(target=blocking_send, daemon=True)
        sender.start()
        assert not done.wait(0.5)
        # ...and returns once the stuck peer is gone (its link closes, the queue drains).
        proc = stuck_peer["_proc"]
        assert isinstance(proc, subprocess.Popen)
        proc.kill()
        assert done.wait(20.0)
    finally:
        bus.shutdown()


def _plant_frames(ff: FrameFactory, k: int, t: float) -> list[can.Message]:
    frames = [ff.bms_pack_state(t, 10.0, 560.0, 80.0)]
    if k % 10 == 0:
        frames += [ff.bms_limits(t, 150.0, 40.0, 26.0, 25.0), ff.bms_cell_voltages(t, 3.88, 3.9)]
    for inv in ("RL", "RR"):
        frames += [ff.inverter_speed(t, inv, 1000.0, 560.0), ff.inverter_current(t, inv, 40.0, 5.0)]
        if k % 10 == 0:
            frames.append(ff.inverter_temps(t, inv, 30.0, 30.0))
    if k % 5 == 0:
        frames.append(ff.vehicle_sensors(t, 25.0, 25.0, 20.0, 5.0))
    return frames


def test_controller_loop_survives_a_peer_that_stops_reading(
    et17_settings: Settings, stuck_peer: dict[str, object]
) -> None:
    clock = SimulatedClock(0.0)
    bus_io = BusIO(lambda: _open(stuck_peer), stall_after_s=et17_settings.bus.stall_after_s)
    service = ControllerService(et17_settings, bus_io, clock)
    capture = StateCapture(service.controller, service.loop.stats, bus_io.counters)
    ff = FrameFactory(et17_settings)
    worst_tick_s = 0.0
    statuses: list[Status] = []
    try:
        for k in range(4000):
            t = clock.now()
            for msg in _plant_frames(ff, k, t):
                service.controller.receive(msg, t)
            t0 = time.perf_counter()
            service.loop.run_once()
            worst_tick_s = max(worst_tick_s, time.perf_counter() - t0)
            out = service.controller.last_output
            assert out is not None
            statuses.append(out.status)
            if out.status is Status.DEGRADED and out.discharge_reason is Reason.TX_STALLED:
                break
        else:
            raise AssertionError(f"no TX_STALLED after 4000 ticks: {bus_io.counters}")
        counters = bus_io.counters
        # (not bus_io.tx_stalled itself: the tick's later frames may already have gone through,
        # the peer's link draining a slot now and then, which clears it within the same tick)
        assert counters.send_stalls > 0 and counters.tx_stalled_episodes == 1
        assert Status.OK in statuses[:50]  # it was healthy before the peer stopped
        # Loose: a blocked Zenoh put would hold a tick for seconds; a stalled send returns at once.
        assert worst_tick_s < 1.0, worst_tick_s
        doc = state_document(capture.layout, "et17", 0, clock.now(), time.time(),
                             capture.capture(), {})
        assert doc["counters"]["bus"]["send_stalls"] == counters.send_stalls
        assert doc["counters"]["bus"]["tx_stalled_episodes"] == 1
        # The peer goes away: its link closes, sends go through again, the stall clears.
        proc = stuck_peer["_proc"]
        assert isinstance(proc, subprocess.Popen)
        proc.kill()
        deadline = time.monotonic() + 20.0
        while bus_io.tx_stalled and time.monotonic() < deadline:
            t = clock.now()
            for msg in _plant_frames(ff, 0, t):
                service.controller.receive(msg, t)
            service.loop.run_once()
            time.sleep(0.001)
        assert not bus_io.tx_stalled
    finally:
        service.bus_io.shutdown()
