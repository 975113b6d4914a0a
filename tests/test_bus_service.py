"""Bus I/O and the service on python-can's virtual interface, driven in simulated time."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from controller.config.settings import Settings
from controller.limits.reasons import Reason, Status
from controller.runtime.bus_io import CAN_ERR_BUSOFF, BusIO
from controller.runtime.clock import SimulatedClock
from controller.runtime.recorder import FrameRecorder
from controller.service import ControllerService
from sim_harness.frames import FrameFactory
from tests.can_helpers import decode_signals, load_dbc
from tests.conftest import CONFIG_ET17, REPO


def _virtual(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, ignore_config=True)


def _read(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


def test_service_receives_and_publishes_on_a_virtual_bus(
    et17_settings: Settings, tmp_path: Path
) -> None:
    channel = f"svc-{os.getpid()}"
    plant = _virtual(channel)
    vehicle_listener = _virtual(channel)
    clock = SimulatedClock(0.0)
    recorder = FrameRecorder(tmp_path / "rec.log", flush_interval_s=0.05)
    service = ControllerService(
        et17_settings, BusIO(lambda: _virtual(channel)), clock, recorder=recorder
    )
    ff = FrameFactory(et17_settings)
    try:
        for k in range(200):
            t = k * 0.01
            plant.send(ff.bms_pack_state(t, 10.0, 560.0, 80.0))
            if k % 10 == 0:
                plant.send(ff.bms_limits(t, 150.0, 40.0, 26.0, 25.0))
                plant.send(ff.bms_cell_voltages(t, 3.88, 3.9))
            for inv in ("RL", "RR"):
                plant.send(ff.inverter_speed(t, inv, 1000.0, 560.0))
                plant.send(ff.inverter_current(t, inv, 40.0, 5.0))
                if k % 10 == 0:
                    plant.send(ff.inverter_temps(t, inv, 30.0, 30.0))
            if k % 5 == 0:
                plant.send(ff.vehicle_sensors(t, 25.0, 25.0, 20.0, 5.0))
            service.loop.run_once()
        out = service.controller.last_output
        assert out is not None and out.status is Status.OK
        assert out.discharge_current_a > 0.0
        # PowerLimits + MotorLimits every tick; the 8 DTI commands on change and at >= 10 Hz.
        assert service.bus_io.counters.sent >= 200 * 2 + 8 * 200 // 10
        received = 0
        while vehicle_listener.recv(timeout=0) is not None:
            received += 1
        assert received >= 200 * 2 + 8 * 200 // 10
        service.shutdown()
        frames = _read(tmp_path / "rec.log")
        assert any(f.is_rx for f in frames) and any(not f.is_rx for f in frames)
        last_limits = [f for f in frames if f.arbitration_id == 0x300][-1]
        status = decode_signals(
            service.controller.outputs.power.message, last_limits.data, decode_choices=False
        )["Status"]
        assert int(status) == Status.FAULT
    finally:
        plant.shutdown()
        vehicle_listener.shutdown()


class _FlakyBus(can.BusABC):
    """A bus whose send fails and which reports bus-off once."""

    def __init__(self) -> None:
        super().__init__(channel="flaky")
        self.sent = 0
        self.queue = [can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF)]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.pop(0) if self.queue else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("tx buffer full")

    def shutdown(self) -> None:
        super().shutdown()


def test_failed_send_is_counted_and_bus_off_reopens() -> None:
    opened: list[_FlakyBus] = []

    def factory() -> can.BusABC:
        bus = _FlakyBus()
        opened.append(bus)
        return bus

    io = BusIO(factory, reopen_delay_s=0.5)
    assert io.send(can.Message(arbitration_id=1, data=b"\x00")) is False
    assert io.counters.send_failures == 1
    io.drain(0.0, lambda m: None)  # the bus-off error frame
    assert io.counters.bus_off == 1 and not io.is_up
    assert io.send(can.Message(arbitration_id=1)) is False  # down: counted, not raised
    io.drain(0.2, lambda m: None)
    assert not io.is_up  # before the reopen delay
    io.drain(0.6, lambda m: None)
    assert io.is_up and io.counters.reopens == 1 and len(opened) == 2
    io.shutdown()


def test_sigterm_sends_fault_frame_flushes_and_exits_zero(tmp_path: Path) -> None:
    rec = tmp_path / "run.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "run",
            "--config",
            str(CONFIG_ET17),
            "--interface",
            "virtual",
            "--channel",
            "sigterm-test",
            "--record",
            str(rec),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not rec.exists() or rec.stat().st_size < 2000):
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    frames = [f for f in can.LogReader(str(rec)) if f.arbitration_id == 0x300]
    assert len(frames) > 10
    db = load_dbc(REPO / "dbc" / "powerctl.dbc")
    last = decode_signals(db.get_message_by_name("PowerLimits"), frames[-1].data,
                          decode_choices=False)
    assert last["Status"] == Status.FAULT and last["ActiveConstraint"] == Reason.SHUTDOWN
    assert last["DischargeCurrentLimit"] == 0


@pytest.mark.skipif(
    not Path("/sys/class/net/vcan0").exists(),
    reason="no vcan0: this kernel has no CAN support (CONFIG_CAN not set);"
    " run deploy/vcan-up.sh where it does",
)
def test_service_on_socketcan_vcan(et17_settings: Settings) -> None:
    bus = can.Bus(interface="socketcan", channel="vcan0", ignore_config=True)
    try:
        io = BusIO(lambda: can.Bus(interface="socketcan", channel="vcan0", ignore_config=True))
        ff = FrameFactory(et17_settings)
        bus.send(ff.bms_pack_state(0.0, 1.0, 550.0, 80.0))
        got: list[can.Message] = []
        deadline = time.monotonic() + 2
        while not got and time.monotonic() < deadline:
            io.drain(0.0, got.append)
        assert got and got[0].arbitration_id == 0x6B0
        io.shutdown()
    finally:
        bus.shutdown()
