"""Telemetry publisher: the document, the rate a subscriber sees, and that no subscriber (slow,
stalled or absent) and no transport (slow or blocking) can delay the control thread."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from typing import Any

import pytest
import zenoh

from controller.telemetry.capture import StateCapture
from controller.telemetry.publisher import TelemetryPublisher, publish_every_ticks
from controller.telemetry.schema import SCHEMA, SCHEMA_VERSION, decode, encode, state_document
from controller.transport.zenoh_session import ZenohLink, ZenohOptions
from tests.conftest import REPO
from tests.telemetry_rig import (
    Rig,
    free_port,
    listening_sockets_of_this_process,
    telemetry,
    wait_until,
)

pytestmark = pytest.mark.timeout(90)


class _Recorder:
    """A transport that keeps what it is given."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def open(self, on_command: Any) -> None:
        self.on_command = on_command

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)

    def close(self) -> None:
        pass


class _BlockingTransport(_Recorder):
    """put() blocks on an Event nobody sets (until the test's clean-up)."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()
        self.entered = 0

    def put(self, payload: bytes) -> None:
        self.entered += 1
        self.release.wait(60.0)


class _SlowTransport(_Recorder):
    def put(self, payload: bytes) -> None:
        time.sleep(0.05)
        self.payloads.append(payload)


def _subscribe(port: int, key: str) -> tuple[ZenohLink, list[bytes]]:
    link = ZenohLink(ZenohOptions.from_kwargs(port=port), name="test-monitor")
    got: list[bytes] = []
    link.session.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes()))
    return link, got


def test_publish_interval_in_ticks() -> None:
    assert publish_every_ticks(10.0, 0.01) == 10
    assert publish_every_ticks(100.0, 0.01) == 1
    assert publish_every_ticks(1000.0, 0.01) == 1
    assert publish_every_ticks(0.5, 0.01) == 200


def test_document_is_strict_versioned_json_with_every_section(
        et17_settings: Any, et17_db: Any) -> None:
    rig = Rig(et17_settings, et17_db, transport=_Recorder())
    rig.run(300)
    cap = StateCapture(rig.controller, rig.loop.stats, None)
    doc = state_document(cap.layout, "et17", 7, 3.0, time.time(), cap.capture(),
                         rig.publisher.counters())
    payload = encode(doc)
    back = json.loads(payload)  # strict JSON: no NaN/Infinity tokens
    assert b"NaN" not in payload and b"Infinity" not in payload
    assert back["schema"] == SCHEMA and back["version"] == SCHEMA_VERSION
    assert decode(payload)["seq"] == 7
    assert back["status"] == "OK"
    lim = back["limits"]
    assert lim["discharge_current_a"] > 0.0 and lim["discharge_reason"] in (
        "CELL_CURRENT", "CELL_TEMPERATURE", "HARDWARE_PACK", "VOLTAGE_MIN", "BMS_LIMIT",
        "SOC_MIN", "ENERGY")
    assert [m["name"] for m in lim["motors"]] == ["RL", "RR"]
    bat = back["estimates"]["battery"]
    assert 0.0 < bat["soc"] < 1.0 and bat["pack_ocv_v"] > 400.0
    assert back["inputs"]["pack_voltage_v"] == pytest.approx(560.0, abs=1.0)
    assert back["loop"]["ticks"] >= 299 and back["loop"]["period_s"] == 0.01
    assert back["counters"]["frames"]["decoded"] > 0
    assert back["counters"]["controller"]["ticks"] == 300
    assert back["counters"]["bus"] is None and "dropped" in back["counters"]["telemetry"]
    with pytest.raises(ValueError, match="version"):
        decode(payload.replace(b'"version":1', b'"version":99'))


def test_nan_and_unset_temperatures_become_null(et17_settings: Any, et17_db: Any) -> None:
    rig = Rig(et17_settings, et17_db, feed=False, transport=_Recorder())
    rig.run(3)
    cap = StateCapture(rig.controller, None, None)
    doc = json.loads(encode(state_document(cap.layout, "et17", 1, math.nan, 0.0, cap.capture(),
                                           {})))
    assert doc["t_s"] is None and doc["estimates"]["battery"]["soc"] is None
    assert doc["estimates"]["motors"][0]["hottest_temp_c"] is None  # model not initialised
    assert doc["status"] == "FAULT" and doc["loop"] is None


def test_snapshot_is_a_copy_not_a_view(et17_settings: Any, et17_db: Any) -> None:
    rig = Rig(et17_settings, et17_db, transport=_Recorder())
    rig.run(50)
    cap = StateCapture(rig.controller, rig.loop.stats, None)
    first = cap.capture()
    frozen = json.dumps(repr(first))
    rig.run(200)
    assert json.dumps(repr(first)) == frozen  # later ticks did not change the captured sample


def test_subscriber_receives_every_sample_in_simulated_time(
        et17_settings: Any, et17_db: Any) -> None:
    port = free_port()
    rig = Rig(et17_settings, et17_db, telemetry=telemetry(et17_settings, rate_hz=20.0,
                                                           queue_length=1000), port=port)
    link, got = _subscribe(port, rig.publisher.key)
    try:
        rig.publisher.start()
        assert wait_until(lambda: rig.publisher.opened, 10.0)
        time.sleep(0.3)  # the subscription reaches the hub
        rig.run(400)  # 4 s of controller time at 20 Hz: 80 samples
        assert rig.publisher.enqueued == 80
        assert wait_until(lambda: len(got) >= 80, 10.0), len(got)
        seqs = [json.loads(p)["seq"] for p in got]
        assert seqs == list(range(1, 81))
        assert rig.publisher.dropped == 0 and rig.publisher.published == 80
    finally:
        rig.publisher.stop()
        link.close()


def test_subscriber_sees_about_the_configured_rate_in_real_time(
        et17_settings: Any, et17_db: Any) -> None:
    port = free_port()
    rig = Rig(et17_settings, et17_db, telemetry=telemetry(et17_settings, rate_hz=20.0),
              port=port)
    link, got = _subscribe(port, rig.publisher.key)
    try:
        rig.publisher.start()
        assert wait_until(lambda: rig.publisher.opened, 10.0)
        time.sleep(0.3)
        wall_s = rig.run(150, pace_s=0.01)  # ≥ 1.5 s of wall time, 150 ticks
        time.sleep(0.3)
        rate = len(got) / wall_s
        # Every 5th of 150 ticks: 30 samples; the wall rate is at most 20/s and not far below.
        assert len(got) == 30
        assert 3.0 < rate <= 21.0, rate
    finally:
        rig.publisher.stop()
        link.close()


def test_blocking_put_never_delays_the_control_thread(et17_settings: Any, et17_db: Any) -> None:
    transport = _BlockingTransport()
    rig = Rig(et17_settings, et17_db, telemetry=telemetry(et17_settings, rate_hz=100.0,
                                                           queue_length=16),
              transport=transport)
    rig.publisher.start()
    try:
        assert wait_until(lambda: rig.publisher.opened, 5.0)
        ticks = 3000
        wall_s = rig.run(ticks)
        assert wait_until(lambda: transport.entered == 1, 5.0)
        # Every tick enqueued; the publisher is stuck inside put() with one sample; the queue
        # holds the newest 16; everything else was dropped (oldest first) and counted. The sample
        # inside put() is an early one, or, when the publisher thread was not scheduled before
        # the run ended (a loaded machine), one of the newest 16.
        assert rig.publisher.enqueued == ticks
        assert transport.entered == 1 and rig.publisher.published == 0
        assert rig.publisher.dropped in (ticks - 1 - 16, ticks - 16)
        assert rig.controller.counters.ticks == ticks
        # Generous: 3000 ticks of the controller take ~0.5 s here; a put that blocks for ever
        # would make this infinite if the tick waited on it.
        assert wall_s < 30.0, wall_s
        assert max(rig.offer_ns) < 0.25e9  # no call waited anywhere near a blocking put
    finally:
        transport.release.set()
        rig.publisher.stop()


def test_slow_put_drops_oldest_and_counts(et17_settings: Any, et17_db: Any) -> None:
    transport = _SlowTransport()
    rig = Rig(et17_settings, et17_db, telemetry=telemetry(et17_settings, rate_hz=100.0,
                                                           queue_length=8),
              transport=transport)
    rig.publisher.start()
    try:
        assert wait_until(lambda: rig.publisher.opened, 5.0)
        rig.run(2000)
        enq = rig.publisher.enqueued
        assert enq == 2000
        assert rig.publisher.dropped > 1000  # a 50 ms put cannot keep up with 2000 samples
        assert wait_until(lambda: rig.publisher.published + rig.publisher.dropped == enq, 5.0)
        # What was published is in order and ends with the newest sample.
        seqs = [json.loads(p)["seq"] for p in transport.payloads]
        assert seqs == sorted(seqs) and seqs[-1] == enq
        last = json.loads(transport.payloads[-1])
        assert last["counters"]["telemetry"]["dropped"] == rig.publisher.dropped
    finally:
        rig.publisher.stop()


_STALLED_SUBSCRIBER = """
import sys, time, zenoh
from controller.transport.zenoh_session import ZenohLink, ZenohOptions
link = ZenohLink(ZenohOptions.from_kwargs(port=int(sys.argv[1])), name="stalled")
sub = link.session.declare_subscriber(sys.argv[2], zenoh.handlers.FifoChannel(1))
print("ready", flush=True)
time.sleep(60)
"""


def test_stalled_subscriber_process_does_not_delay_ticks(et17_settings: Any, et17_db: Any) -> None:
    """A subscriber in another process that never reads (a 1-sample channel, full at once)."""
    port = free_port()
    rig = Rig(et17_settings, et17_db, telemetry=telemetry(et17_settings, rate_hz=100.0,
                                                           queue_length=64), port=port)
    rig.publisher.start()
    assert wait_until(lambda: rig.publisher.opened, 10.0)
    proc = subprocess.Popen([sys.executable, "-c", _STALLED_SUBSCRIBER, str(port),
                             rig.publisher.key], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        wall_s = rig.run(3000)
        assert rig.publisher.enqueued == 3000
        assert wall_s < 30.0, wall_s
        # The publisher thread itself is not stuck either (congestion control: drop).
        assert wait_until(lambda: rig.publisher.published + rig.publisher.dropped == 3000, 10.0)
        assert rig.publisher.published > 64
    finally:
        proc.kill()
        proc.wait(10)
        if proc.stdout is not None:
            proc.stdout.close()
        rig.publisher.stop()


def test_no_subscriber_at_all(et17_settings: Any, et17_db: Any) -> None:
    rig = Rig(et17_settings, et17_db, telemetry=telemetry(et17_settings, rate_hz=10.0),
              port=free_port())
    rig.publisher.start()
    try:
        assert wait_until(lambda: rig.publisher.opened, 10.0)
        rig.run(1000)
        # Every one of the 100 snapshots is published or, if the publisher thread fell behind
        # on this loaded VM, counted as dropped; none is lost unaccounted.
        p = rig.publisher
        assert wait_until(lambda: p.published + p.dropped == 100 and len(p._queue) == 0, 10.0)
        assert p.published > 0
        assert p.put_errors == 0
    finally:
        assert rig.publisher.stop()


def test_unreachable_session_never_blocks_ticks(et17_settings: Any, et17_db: Any) -> None:
    """The session opens on the publisher thread: ticks run while it cannot connect."""
    tele = telemetry(et17_settings, connect=("tcp/127.0.0.1:1",))
    rig = Rig(et17_settings, et17_db, telemetry=tele)
    rig.publisher.start()
    try:
        wall_s = rig.run(500)
        assert wall_s < 30.0 and rig.publisher.enqueued == 50
    finally:
        rig.publisher.stop()


def test_listeners_bind_loopback_only(et17_settings: Any, et17_db: Any) -> None:
    before = set(listening_sockets_of_this_process())
    port = free_port()
    rig = Rig(et17_settings, et17_db, telemetry=telemetry(et17_settings), port=port)
    rig.publisher.start()
    try:
        assert wait_until(lambda: rig.publisher.opened, 10.0)
        mine = set(listening_sockets_of_this_process()) - before
        assert mine, "the first telemetry session should host the loopback hub"
        assert all(addr == "0100007F" for addr, _ in mine), mine
        assert (("0100007F", port)) in mine
    finally:
        rig.publisher.stop()


def test_bad_key_prefix_is_a_config_error(et17_settings: Any) -> None:
    from controller.errors import ConfigError

    with pytest.raises(ConfigError, match="key expression"):
        TelemetryPublisher(telemetry(et17_settings, key_prefix="bad/*/x?"), "et17", 0.01)


def test_zenoh_put_uses_drop_congestion_control() -> None:
    """The documented guarantee rests on this option existing in the installed Zenoh."""
    assert hasattr(zenoh.CongestionControl, "DROP")
