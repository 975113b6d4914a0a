"""What the runtime must hold: staleness, malformed frames, 0 V DC link, in simulated time."""

from __future__ import annotations

import math

import can
import pytest

from controller.config.settings import Settings
from controller.limits.reasons import Reason, Status
from sim_harness.sil import SilRig


@pytest.fixture
def rig(et17_settings: Settings) -> SilRig:
    r = SilRig(et17_settings)
    r.run(3.0)  # settle: all messages fresh, limits ramped up through the slew limiter
    return r


def test_steady_state_is_ok_with_positive_limits(rig: SilRig) -> None:
    out = rig.tick()
    assert out.status is Status.OK
    assert out.discharge_current_a > 50.0
    assert out.charge_current_a > 5.0
    assert all(m > 50.0 for m in out.motor_current_a)


def test_stale_bms_falls_to_safe_values_within_two_ticks(
    rig: SilRig, et17_settings: Settings
) -> None:
    timeout = et17_settings.messages["BMS_PackState"].timeout_s
    period = et17_settings.loop.period_s
    safe = et17_settings.limits.safe_discharge_current_a
    rig.switches.bms_pack = False
    t_stop = rig.t_s
    rows = rig.run(timeout + 3 * period)
    deadline = t_stop + timeout + 2 * period
    after = [r for r in rows if r[0] >= deadline - 1e-9]
    assert after, "ran past the deadline"
    for _t, dis, chg, reason, status in after:
        assert dis == pytest.approx(safe) and chg == pytest.approx(
            et17_settings.limits.safe_charge_current_a
        )
        assert status == Status.FAULT
        assert reason == Reason.STALE_BMS_PACKSTATE
    # Recovery only through the rate limiter: never one jump.
    rig.switches.bms_pack = True
    rate = et17_settings.limits.increase_rate_a_per_s
    rows = rig.run(3.0)
    previous = safe
    for _t, dis, _chg, _reason, _status in rows:
        assert dis - previous <= rate * period + 1e-6
        previous = dis
    assert rows[-1][1] > 50.0 and rows[-1][4] == Status.OK


def test_one_inverter_silent_takes_its_motor_to_safe(rig: SilRig, et17_settings: Settings) -> None:
    rig.switches.inverters["RR"] = False
    rig.run(0.5)
    out = rig.tick()
    assert out.motor_current_a[1] == pytest.approx(et17_settings.limits.safe_motor_current_a)
    assert out.motor_reason[1] is Reason.STALE_INVERTER_RR
    assert out.motor_current_a[0] > 50.0
    assert out.status is Status.DEGRADED


def _garbage(rig: SilRig) -> list[can.Message]:
    pack_state = rig.ff.message("BMS_PackState")
    good = rig.ff.bms_pack_state(rig.t_s, 20.0, 500.0, 80.0)
    frames = [
        can.Message(
            arbitration_id=pack_state.frame_id, data=bytes(good.data[:5]), is_extended_id=False
        ),  # wrong DLC
        can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False),  # unknown ID
        can.Message(arbitration_id=0x6B0, data=bytes(8), is_extended_id=True),  # wrong ID type
    ]
    bad_sum = bytearray(good.data)
    bad_sum[0] ^= 0x10  # a bit flip: the Orion checksum no longer matches
    frames.append(
        can.Message(arbitration_id=pack_state.frame_id, data=bad_sum, is_extended_id=False)
    )
    # Voltage beyond the DBC range (raw 0xFFFF = 6553.5 V > 1000 V), checksum made valid.
    from controller.can_crc import orion_checksum

    out_of_range = bytearray(good.data)
    out_of_range[2:4] = b"\xff\xff"
    out_of_range[7] = orion_checksum(pack_state.frame_id, out_of_range)
    frames.append(
        can.Message(arbitration_id=pack_state.frame_id, data=out_of_range, is_extended_id=False)
    )
    # Implausible pack current (DBC-valid 3000 A, outside the configured ±1000 A).
    frames.append(rig.ff.bms_pack_state(rig.t_s, 3000.0, 500.0, 80.0))
    return frames


def test_malformed_frames_are_counted_and_never_raise_a_limit(et17_settings: Settings) -> None:
    clean, dirty = SilRig(et17_settings), SilRig(et17_settings)
    clean_rows = clean.run(2.0)
    dirty_rows = []
    for _ in range(len(clean_rows)):
        dirty.extra_frames = _garbage(dirty)
        t = dirty.t_s
        out = dirty.tick()
        dirty_rows.append((t, out.discharge_current_a, out.charge_current_a))
    c = dirty.controller.signal_map.counters
    n = len(clean_rows)
    assert c.wrong_dlc == n and c.unknown_id == 2 * n and c.bad_checksum == n
    assert c.out_of_dbc_range == n and c.implausible == n
    for (_, d_clean, c_clean, *_), (_, d_dirty, c_dirty) in zip(
        clean_rows, dirty_rows, strict=True
    ):
        assert d_dirty <= d_clean + 1e-9 and c_dirty <= c_clean + 1e-9


def test_nan_after_scaling_is_rejected(et17_settings: Settings) -> None:
    """A mapping whose scaling overflows gives inf/NaN: counted and ignored, never used."""
    import dataclasses

    inputs = dict(et17_settings.inputs)
    inputs["pack_voltage_v"] = dataclasses.replace(
        inputs["pack_voltage_v"], scale=1e308, max=math.inf
    )
    settings = dataclasses.replace(et17_settings, inputs=inputs)
    rig = SilRig(settings)
    rig.run(0.5)
    assert rig.controller.signal_map.counters.not_finite > 0
    out = rig.tick()
    assert out.status is Status.FAULT and out.discharge_current_a == 0.0


def test_zero_volt_dc_link_is_voltage_not_valid(rig: SilRig, et17_settings: Settings) -> None:
    ekf = rig.controller.battery.ekf
    assert ekf is not None
    soc_before, skipped_before = ekf.soc, ekf.n_skipped
    rig.plant.dc_link_voltage_override_v = 0.0
    rig.plant.pack_current_a = 0.0
    rows = rig.run(0.5)
    out = rig.controller.last_output
    assert out is not None
    assert out.status is Status.DEGRADED
    assert out.discharge_reason is Reason.VOLTAGE_NOT_VALID
    assert out.discharge_current_a == pytest.approx(et17_settings.limits.safe_discharge_current_a)
    # The 0 V samples are not fused: SoC is not dragged towards an empty pack.
    assert ekf.n_skipped >= skipped_before + len(rows) - 1
    assert ekf.soc == pytest.approx(soc_before, abs=1e-3)
    # Voltage back: recovery through the slew limiter.
    rig.plant.dc_link_voltage_override_v = None
    rig.run(2.0)
    assert rig.tick().status is Status.OK


def test_controller_never_starts_from_a_zero_volt_pack(et17_settings: Settings) -> None:
    rig = SilRig(et17_settings)
    rig.plant.dc_link_voltage_override_v = 0.0
    rig.run(1.0)
    assert not rig.controller.battery.ready  # no SoC guessed from 0 V
    rig.plant.dc_link_voltage_override_v = None
    rig.run(0.2)
    assert rig.controller.battery.ready
    assert rig.controller.battery.soc == pytest.approx(rig.pack.soc, abs=0.05)


def test_stale_bms_current_is_counted_from_the_inverters(
    rig: SilRig, et17_settings: Settings
) -> None:
    """While the BMS pack frame is stale the EKF keeps counting charge with the inverters' DC
    currents (limits stay at the safe values); with the inverters silent too it holds."""
    b = et17_settings.battery
    ekf = rig.controller.battery.ekf
    assert ekf is not None
    rig.plant.pack_current_a = 100.0
    rig.run(0.2)
    rig.switches.bms_pack = False
    soc0 = ekf.soc
    rig.run(10.0)
    out = rig.tick()
    assert out.status is Status.FAULT and out.discharge_reason is Reason.STALE_BMS_PACKSTATE
    q_as = rig.controller.cell.capacity_ah(25.0) * 3600.0 * b.n_parallel
    expected = 100.0 * 10.0 / q_as
    assert soc0 - ekf.soc == pytest.approx(expected, rel=0.1)
    for unit in et17_settings.motor.units:
        rig.switches.inverters[unit.inverter] = False
    rig.run(1.0)
    soc1 = ekf.soc
    rig.run(5.0)
    assert ekf.soc == pytest.approx(soc1, abs=1e-9)


def test_fresh_bms_current_is_counted_while_another_bms_frame_is_stale(
    rig: SilRig, et17_settings: Settings
) -> None:
    """BMS_Limits stale faults the pack limits, but the pack current's own frame is fresh: the
    EKF counts the measured current (not a stand-in), even with the inverters silent."""
    b = et17_settings.battery
    ekf = rig.controller.battery.ekf
    assert ekf is not None
    rig.plant.pack_current_a = 100.0
    rig.switches.bms_limits = False
    for unit in et17_settings.motor.units:
        rig.switches.inverters[unit.inverter] = False
    rig.run(1.0)
    assert rig.tick().status is Status.FAULT
    soc0 = ekf.soc
    rig.run(10.0)
    q_as = rig.controller.cell.capacity_ah(25.0) * 3600.0 * b.n_parallel
    assert soc0 - ekf.soc == pytest.approx(100.0 * 10.0 / q_as, rel=0.1)


def test_stand_in_current_widens_the_soc_sigma(rig: SilRig, et17_settings: Settings) -> None:
    """Counting with a stand-in current (inverter sum, or 0 A) widens σ_SoC by its bias bound:
    by current_mismatch_a × Δt / Q with the inverters, by the pack maximum without them."""
    b = et17_settings.battery
    ekf = rig.controller.battery.ekf
    assert ekf is not None
    q_as = rig.controller.cell.capacity_ah(25.0) * 3600.0 * b.n_parallel
    rig.switches.bms_pack = False
    rig.run(1.0)  # past the timeout
    s0 = ekf.soc_sigma
    rig.run(10.0)
    grown = ekf.soc_sigma - s0
    aux = et17_settings.plausibility.current_mismatch_a * 10.0 / q_as
    assert grown == pytest.approx(aux, rel=0.1)
    for unit in et17_settings.motor.units:
        rig.switches.inverters[unit.inverter] = False
    rig.run(1.0)
    s1 = ekf.soc_sigma
    rig.run(1.0)
    unknown = et17_settings.limits.pack_discharge_max_a * 1.0 / q_as
    assert ekf.soc_sigma - s1 == pytest.approx(unknown, rel=0.1)
