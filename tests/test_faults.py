"""Fault injection in software-in-the-loop, in simulated time (table in docs/faults.md).

Every scenario asserts: limits never rise because of the fault, the right reason and status, and
recovery only through the rate limiter.
"""

from __future__ import annotations

import dataclasses
import random
from pathlib import Path

import can
import pytest

from controller.config.settings import Settings
from controller.limits.reasons import Reason, Status
from controller.runtime.clock import SimulatedClock
from controller.runtime.loop import FixedStepLoop
from sim_harness.sil import SilRig


@pytest.fixture
def rig(et17_settings: Settings) -> SilRig:
    r = SilRig(et17_settings)
    r.run(3.0)
    return r


def _never_above(rows: list[tuple], limit_a: float) -> None:
    for row in rows:
        assert row[1] <= limit_a + 1e-9, row


def _recovers_through_slew(rig: SilRig, start_a: float, duration_s: float = 3.0) -> None:
    rate = rig.settings.limits.increase_rate_a_per_s
    prev = start_a
    rows = rig.run(duration_s)
    for row in rows:
        assert row[1] - prev <= rate * rig.period_s + 1e-6, row
        prev = row[1]
    assert rows[-1][4] == Status.OK


def test_bms_silent(rig: SilRig) -> None:
    before = rig.tick().discharge_current_a
    rig.switches.bms_pack = rig.switches.bms_limits = rig.switches.bms_cells = False
    rows = rig.run(0.5)
    _never_above(rows, before)
    assert rows[-1][3] == Reason.STALE_BMS_PACKSTATE and rows[-1][4] == Status.FAULT
    assert rows[-1][1] == rig.settings.limits.safe_discharge_current_a
    rig.switches.bms_pack = rig.switches.bms_limits = rig.switches.bms_cells = True
    _recovers_through_slew(rig, rows[-1][1])


def test_one_inverter_silent(rig: SilRig) -> None:
    rig.switches.inverters["RL"] = False
    rig.run(0.3)
    out = rig.tick()
    assert out.motor_reason[0] is Reason.STALE_INVERTER_RL
    assert out.motor_current_a[0] == rig.settings.limits.safe_motor_current_a
    assert out.motor_reason[1] is not Reason.STALE_INVERTER_RL and out.motor_current_a[1] > 0
    assert out.status is Status.DEGRADED
    rig.switches.inverters["RL"] = True
    rate = rig.settings.limits.motor_increase_rate_a_per_s
    prev = out.motor_current_a[0]
    for _ in range(200):
        m = rig.tick().motor_current_a[0]
        assert m - prev <= rate * rig.period_s + 1e-6
        prev = m
    assert rig.tick().status is Status.OK


def test_frame_burst(rig: SilRig) -> None:
    """500 extra frames in one tick (a babbling node): processed or counted, nothing raised."""
    before = rig.tick()
    burst = [rig.ff.bms_pack_state(rig.t_s, 20.0, 560.0, 80.0) for _ in range(250)]
    burst += [can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)] * 250
    rig.extra_frames = burst
    after = rig.tick()
    assert after.discharge_current_a <= before.discharge_current_a + 1e-9
    assert rig.controller.signal_map.counters.unknown_id >= 250


def test_duplicated_and_out_of_order_timestamps(et17_settings: Settings) -> None:
    """Log time that repeats or goes backwards: no integration backwards, no crash, no rise."""
    from controller.runtime.controller import Controller
    from controller.runtime.dbc import load_settings_dbc
    from sim_harness.replay.engine import replay_stepped
    from sim_harness.synthetic import generate_frames

    frames = list(generate_frames(et17_settings, 3.0, seed=5))
    rng = random.Random(1)
    for f in frames[500:1500]:
        f.timestamp += rng.choice((0.0, -0.02, -0.5, 0.0))  # duplicates and back-steps
    clean = Controller(et17_settings, load_settings_dbc(et17_settings))
    messy = Controller(et17_settings, load_settings_dbc(et17_settings))
    replay_stepped(clean, generate_frames(et17_settings, 3.0, seed=5), lambda m: None)
    summary = replay_stepped(messy, frames, lambda m: None)
    assert summary.ticks > 100
    assert messy.last_output is not None and clean.last_output is not None
    assert messy.last_output.discharge_current_a <= clean.last_output.discharge_current_a + 1e-6


def test_counter_jump_and_stuck_counter(et17_settings: Settings, tmp_path: Path) -> None:
    """A message with a rolling counter: a jump is counted, a repeated counter is rejected."""
    dbc = tmp_path / "counter.dbc"
    dbc.write_text(
        'VERSION ""\nNS_ :\nBS_:\nBU_: A\n'
        "BO_ 1280 Sensor: 2 A\n"
        ' SG_ Coolant : 0|8@1+ (1,0) [0|120] "degC" A\n'
        ' SG_ Counter : 8|4@1+ (1,0) [0|15] "" A\n'
    )
    messages = dict(et17_settings.messages)
    messages["Sensor"] = dataclasses.replace(messages["VehicleSensors"], counter_signal="Counter")
    inputs = dict(et17_settings.inputs)
    inputs["ambient_temp_c"] = dataclasses.replace(
        inputs["ambient_temp_c"], message="Sensor", signal="Coolant"
    )
    settings = dataclasses.replace(
        et17_settings,
        messages=messages,
        inputs=inputs,
        dbc=dataclasses.replace(
            et17_settings.dbc,
            files=(*[str(et17_settings.resolve(f)) for f in et17_settings.dbc.files], str(dbc)),
        ),
    )
    rig = SilRig(settings)
    sm = rig.controller.signal_map
    for counter in (0, 1, 2, 5, 5, 5, 6):
        rig.controller.receive(
            can.Message(arbitration_id=1280, is_extended_id=False, data=bytes([30, counter])), 0.0
        )
    assert sm.counters.counter_jumps == 1
    assert sm.counters.repeated_counter == 2


def test_bit_flips(rig: SilRig) -> None:
    """Random single-bit flips on every frame: checksummed frames are dropped, limits never rise."""
    rng = random.Random(7)
    reference = SilRig(rig.settings)
    reference.run(3.0)

    def flip(frame: can.Message) -> list[can.Message]:
        data = bytearray(frame.data)
        bit = rng.randrange(8 * len(data))
        data[bit // 8] ^= 1 << (bit % 8)
        return [
            can.Message(
                arbitration_id=frame.arbitration_id,
                data=data,
                is_extended_id=frame.is_extended_id,
                timestamp=frame.timestamp,
            )
        ]

    rig.frame_filter = flip
    rows = rig.run(1.0)
    ref_rows = reference.run(1.0)
    for (_, dis, chg, *_), (_, rdis, rchg, *_) in zip(rows, ref_rows, strict=True):
        assert dis <= rdis + 1e-6 and chg <= rchg + 1e-6
    assert rig.controller.signal_map.counters.bad_checksum > 50


def test_stuck_current_sensor_is_implausible(rig: SilRig) -> None:
    """The BMS current freezes at 0 A while the inverters draw 150 A: IMPLAUSIBLE_INPUT."""
    before = rig.tick().discharge_current_a

    def stuck(frame: can.Message) -> list[can.Message]:
        if frame.arbitration_id == 0x6B0:
            v = rig.pack.terminal_voltage(rig.plant.pack_current_a, rig.plant.cell_temp_c)
            return [rig.ff.bms_pack_state(frame.timestamp, 0.0, v, 100 * rig.pack.soc)]
        return [frame]

    rig.frame_filter = stuck
    rig.plant.pack_current_a = 150.0
    rows = rig.run(1.0)
    _never_above(rows, before)
    assert rows[-1][3] == Reason.IMPLAUSIBLE_INPUT and rows[-1][4] == Status.FAULT
    rig.frame_filter = None
    rig.plant.pack_current_a = 20.0
    _recovers_through_slew(rig, rows[-1][1])


def test_drifting_current_offset(rig: SilRig) -> None:
    """A current-sensor offset drifting at 20 A/s: caught by the cross-check once it exceeds
    the tolerance; the limits never rise while it drifts."""
    before = rig.tick().discharge_current_a
    offset = [0.0]

    def drift(frame: can.Message) -> list[can.Message]:
        if frame.arbitration_id == 0x6B0:
            offset[0] += 20.0 * rig.period_s
            v = rig.pack.terminal_voltage(rig.plant.pack_current_a, rig.plant.cell_temp_c)
            return [
                rig.ff.bms_pack_state(
                    frame.timestamp, rig.plant.pack_current_a - offset[0], v, 100 * rig.pack.soc
                )
            ]
        return [frame]

    rig.frame_filter = drift
    rows = rig.run(4.0)
    _never_above(rows, before)
    tol = rig.settings.plausibility.current_mismatch_a
    first = next(r for r in rows if r[3] == Reason.IMPLAUSIBLE_INPUT)
    t_exceed = rows[0][0] + tol / 20.0
    assert first[0] <= t_exceed + rig.settings.plausibility.persist_s + 0.1


def test_bus_off_and_recovery(rig: SilRig) -> None:
    """Bus-off: no frames at all for 0.7 s (the bus is reopened after reopen_delay_s)."""
    before = rig.tick().discharge_current_a
    sw = rig.switches
    sw.bms_pack = sw.bms_limits = sw.bms_cells = sw.sensors = False
    sw.inverters = {k: False for k in sw.inverters}
    rows = rig.run(0.7)
    _never_above(rows, before)
    assert rows[-1][4] == Status.FAULT and rows[-1][1] == 0.0
    sw.bms_pack = sw.bms_limits = sw.bms_cells = sw.sensors = True
    sw.inverters = {k: True for k in sw.inverters}
    _recovers_through_slew(rig, rows[-1][1])


def test_clock_jump_forward_and_back(rig: SilRig) -> None:
    before = rig.tick().discharge_current_a
    rig.t_s += 5.0  # forward: everything is suddenly 5 s old
    out = rig.tick()
    assert out.status is Status.FAULT and out.discharge_current_a <= before
    rig.run(3.0)
    assert rig.tick().status is Status.OK
    # Backwards by 10 s with the BMS gone: ages are kept, so it still goes stale on time.
    rig.switches.bms_pack = False
    rig.t_s -= 10.0
    rows = rig.run(0.3)
    assert rig.controller.counters.clock_jumps == 1
    assert rows[-1][3] == Reason.STALE_BMS_PACKSTATE and rows[-1][4] == Status.FAULT


def test_overrunning_step(et17_settings: Settings) -> None:
    """A tick that takes 55 ms (injected): counted, the loop skips ahead, the models integrate
    the elapsed time, limits stay sane."""
    rig = SilRig(et17_settings)
    rig.run(2.0)
    clock = SimulatedClock(rig.t_s)
    ticks = [0]

    def body(t: float) -> None:
        rig.t_s = t
        rig.tick()
        ticks[0] += 1
        if ticks[0] == 50:
            clock.advance(0.055)

    loop = FixedStepLoop(clock, et17_settings.loop.period_s, body)
    soc_before = rig.controller.battery.soc
    loop.run(lambda: False, max_ticks=100)
    assert loop.stats.overruns == 1 and loop.stats.skipped_ticks == 5
    assert rig.controller.last_output is not None
    assert rig.controller.last_output.status is Status.OK
    assert rig.controller.battery.soc < soc_before  # time was integrated, not lost
