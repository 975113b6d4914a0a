"""The simulator's per-tick fast paths give the same bits as the straightforward code they replace.

Each reference below is the plain version (helper calls, min()/max(), one noise draw per call,
the numpy table evaluation); the fast path must agree exactly, so a seeded run's frames and
summary do not move when the loop is made faster.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from controller.battery.tables import Table2D
from controller.config.settings import Settings
from controller.runtime.dbc import load_settings_dbc
from sim_harness.sim.battery import SocSlice
from sim_harness.sim.config import SimSettings
from sim_harness.sim.plant import Plant
from sim_harness.sim.powertrain import CUT_NONE, CUT_REGEN, PlantLimits, Powertrain
from sim_harness.sim.sensors import Encoder, Noise, PlantView, SensorFrames


def test_noise_take_is_the_gauss_sequence_across_blocks() -> None:
    a, b = Noise(7, block=5), Noise(7, block=5)
    rng = random.Random(1)
    for _ in range(200):
        n = rng.randint(0, 12)  # more than a block at times
        buf, i = a.take(n)
        got = buf[i:i + n]
        want = [b.gauss(0.0, 1.0) for _ in range(n)]
        assert got == want


def test_soc_slice_is_table_evaluate_to_the_bit() -> None:
    rng = np.random.default_rng(3)
    grid = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 13)]))
    table = Table2D(grid, [25.0], rng.uniform(3.0, 4.2, (grid.size, 1)))
    soc = np.concatenate([rng.uniform(-0.2, 1.2, 500), grid, [0.0, 1.0, -0.0]])
    want = table.evaluate(np.clip(soc, 0.0, 1.0), np.full(soc.size, 31.0))
    got = SocSlice(table)(soc)
    assert np.array_equal(got, want)
    with pytest.raises(ValueError):
        SocSlice(Table2D([0.0, 1.0], [0.0, 25.0], [[1.0, 2.0], [3.0, 4.0]]))


def test_group_refresh_matches_the_vector_evaluation(settings: Settings, sim: SimSettings) -> None:
    plant = Plant(settings, load_settings_dbc(settings), sim, seed=5)
    p = plant.pack
    for temp_c, soc, amps in ((40.0, 0.7, 80.0), (10.0, 0.3, -20.0), (25.0, 0.95, 0.0)):
        p.temp_c, p.cell.soc = temp_c, soc
        p.refresh_groups(amps)
        soc_g = p.soc0 + p.soc_offset - (p.soc0 - soc) / p.capacity_factor
        t_g = p.ambient_c + p.cooling_factor * (temp_c - p.ambient_c)
        ocv_g = p.params.ocv_v.evaluate(np.clip(soc_g, 0.0, 1.0), t_g)
        drop = p.params.r0_ohm(soc, temp_c) * (amps / p.np_) + sum(p.cell.v_rc_v)
        v_g = ocv_g - p.resistance_factor * drop
        assert p.delta_ocv_v == float(ocv_g.sum()) - p.ns * p.cell.ocv(temp_c)
        assert (p.cell_v_min, p.cell_v_max) == (float(v_g.min()), float(v_g.max()))
        assert (p.cell_t_min, p.cell_t_max) == (float(t_g.min()), float(t_g.max()))
        assert p.group_soc_min == float(soc_g.min())


def _reference_build(sf: SensorFrames, noise: Noise, k: int, plant: PlantView
                     ) -> list[tuple[int, bool, bytes]]:
    """The frames of tick k the plain way: one gauss() call per noisy field, Encoder.payload."""
    cfg, g = sf.cfg, noise.gauss
    out = []

    def add(enc: Encoder, values: Sequence[float]) -> None:
        out.append((enc.frame_id, enc.is_extended, bytes(enc.payload(values))))

    if k % sf.div_pack == 0:
        add(sf.pack, (
            plant.pack_current_a + cfg.pack_current_offset_a + g(0.0, cfg.pack_current_noise_a),
            plant.pack_voltage_v + cfg.pack_voltage_offset_v + g(0.0, cfg.pack_voltage_noise_v),
            plant.bms_soc_pct, 1.0, 0.0))
    if k % sf.div_slow == 0:
        add(sf.limits, (plant.bms_dcl_a, plant.bms_ccl_a,
                        plant.cell_temp_max_c + g(0.0, cfg.temp_noise_c),
                        plant.cell_temp_min_c + g(0.0, cfg.temp_noise_c), 0.0))
        lo = plant.cell_v_min + g(0.0, cfg.cell_voltage_noise_v)
        hi = plant.cell_v_max + g(0.0, cfg.cell_voltage_noise_v)
        add(sf.cells, (lo, hi, plant.cell_v_mean, 0.0))
    for m, (spd, cur, tmp) in enumerate(sf.inv):
        if k % sf.div_inv == 0:
            add(spd, (plant.motor_rpm * sf.pole_pairs, 0.0, plant.pack_voltage_v))
            add(cur, (plant.phase_peak_a[m] + g(0.0, cfg.phase_current_noise_a),
                      plant.inverter_dc_a[m] + g(0.0, cfg.dc_current_noise_a)))
        if k % sf.div_inv_t == 0:
            add(tmp, (plant.inverter_temp_c[m] + g(0.0, cfg.temp_noise_c),
                      plant.motor_sensor_temp_c[m] + cfg.motor_temp_offset_c
                      + g(0.0, cfg.temp_noise_c), 0.0))
    if k % sf.div_sens == 0:
        c = plant.coolant_temp_c
        add(sf.sensors, (c + cfg.coolant_offset_rl_c + g(0.0, cfg.temp_noise_c),
                         c + cfg.coolant_offset_rr_c + g(0.0, cfg.temp_noise_c),
                         plant.ambient_temp_c + g(0.0, cfg.temp_noise_c),
                         max(0.0, plant.speed_mps + g(0.0, cfg.speed_noise_mps))))
    return out


def test_build_raw_matches_the_plain_frame_building(settings: Settings, sim: SimSettings) -> None:
    db = load_settings_dbc(settings)
    fast = SensorFrames(settings, db, sim.sensors, 11)
    ref = SensorFrames(settings, db, sim.sensors, 11)
    ref_noise = Noise(11)
    view = PlantView(len(settings.motor.units))
    rng = random.Random(4)
    for k in range(400):
        view.pack_current_a = rng.uniform(-50.0, 250.0)
        view.pack_voltage_v = rng.uniform(450.0, 600.0)
        view.bms_soc_pct = rng.uniform(0.0, 100.0)
        view.cell_v_min, view.cell_v_max = rng.uniform(3.0, 3.8), rng.uniform(3.8, 4.2)
        view.cell_temp_max_c = rng.uniform(20.0, 60.0)
        view.motor_rpm = rng.uniform(0.0, 6000.0)
        view.phase_peak_a = [rng.uniform(-300.0, 300.0) for _ in view.phase_peak_a]
        view.speed_mps = rng.uniform(0.0, 0.05) if k % 3 else rng.uniform(0.0, 30.0)
        got = [(a, e, bytes(d)) for a, e, d in fast.build_raw(k, view)]
        assert got == _reference_build(ref, ref_noise, k, view)


def _envelope_nm(pt: Powertrain, v_mps: float) -> float:
    """Largest |torque| [N·m] the motor can give at this speed (the reference's helper)."""
    w = v_mps * pt._w_per_mps
    if w >= pt._w_max:
        return 0.0
    return min(pt.cfg.max_torque_nm, pt._p_max / w) if w > 1e-6 else pt.cfg.max_torque_nm


def _copper_c(pt: Powertrain, winding_c: float) -> float:
    cfg = pt.cfg
    r = cfg.phase_resistance_ohm * (1.0 + cfg.resistance_alpha_per_k * (winding_c - 20.0))
    return 3.0 * r / (pt._kt * pt._kt)


def _power_w(pt: Powertrain, t_nm: float, w: float, c: float, p_fe: float) -> float:
    mech = t_nm * w + c * t_nm * t_nm + p_fe
    return mech / pt._eta if mech >= 0.0 else mech * pt._eta


def _reference_drive(pt: Powertrain, torque_request_nm: float, v_mps: float, e: float,
                     r: float, lim: PlantLimits, winding_c: list[float],
                     charge_reason: int) -> tuple[list[float], ...]:
    """Powertrain.drive as first written (helpers, min/max, any/sum), for the pack (E, R)."""
    n = pt.n
    charge_cut = CUT_REGEN + charge_reason
    w = v_mps * pt._w_per_mps
    speed_rpm = w * 30.0 / math.pi
    p_fe = pt.cfg.iron_loss_w_per_krpm2 * (speed_rpm / 1000.0) ** 2
    env = _envelope_nm(pt, v_mps)
    t_req = max(-env, min(env, torque_request_nm))
    motoring = t_req >= 0.0
    p_dis, p_chg = lim.discharge_w / n, lim.charge_w / n
    cs, p, t, cut = [0.0] * n, [0.0] * n, [0.0] * n, [CUT_NONE] * n
    for k in range(n):
        c = cs[k] = _copper_c(pt, winding_c[k])
        i_ac = (lim.inverter_ac_peak_a[k] if motoring else lim.inverter_ac_brake_peak_a[k]) \
            * pt.peak_to_rms
        i_lim = min(lim.motor_rms_a[k], i_ac)
        tk = t_req
        if abs(tk) > pt._kt * i_lim:
            tk = math.copysign(pt._kt * i_lim, tk)
            cut[k] = lim.motor_reason[k]
        pk = _power_w(pt, tk, w, c, p_fe)
        if pk > p_dis:
            pk, cut[k] = p_dis, lim.reason
            tk = pt._torque(pk, w, c, p_fe)
        elif pk < -p_chg:
            pk, cut[k] = -p_chg, charge_cut
            tk = pt._torque(pk, w, c, p_fe)
        t[k], p[k] = tk, pk
    disc = e * e - 4.0 * r * sum(p)
    v = 0.5 * (e + math.sqrt(disc)) if disc > 0.0 else 0.5 * e
    caps = [min(lim.inverter_dc_a[k], lim.discharge_a / n) for k in range(n)]
    bcaps = [min(lim.inverter_dc_brake_a[k], lim.charge_a / n) for k in range(n)]
    fixed = [False] * n
    i_dc = [0.0] * n
    i_fixed = 0.0
    for k in range(n):
        ik = p[k] / v
        if ik > caps[k]:
            fixed[k], i_fixed, i_dc[k], cut[k] = True, i_fixed + caps[k], caps[k], lim.reason
        elif ik < -bcaps[k]:
            fixed[k], i_fixed, i_dc[k], cut[k] = True, i_fixed - bcaps[k], -bcaps[k], charge_cut
    if any(fixed):
        p_free = sum(p[k] for k in range(n) if not fixed[k])
        b = e - r * i_fixed
        disc = b * b - 4.0 * r * p_free
        v = 0.5 * (b + math.sqrt(disc)) if disc > 0.0 else 0.5 * b
        for k in range(n):
            if fixed[k]:
                p[k] = v * i_dc[k]
                t[k] = pt._torque(p[k], w, cs[k], p_fe)
    i_tot = 0.0
    i_rms, loss = [0.0] * n, [0.0] * n
    for k in range(n):
        if not fixed[k]:
            i_dc[k] = p[k] / v
        i_tot += i_dc[k]
        i_rms[k] = abs(t[k]) / pt._kt
        loss[k] = abs(p[k] - t[k] * w)
    return t, p, i_dc, i_rms, loss, [float(c) for c in cut], [i_tot, p_fe, speed_rpm]


class _FixedPack:
    """A pack stand-in with a given (E, R)."""

    def __init__(self, e: float, r: float) -> None:
        self.e, self.r = e, r

    def emf_and_resistance(self) -> tuple[float, float]:
        return self.e, self.r


def test_drive_matches_the_plain_code(sim: SimSettings) -> None:
    rng = random.Random(9)
    pt = Powertrain(sim.powertrain, 2, 1.0 / math.sqrt(2.0), 4.5, 0.23)
    for _ in range(3000):
        lim = PlantLimits(
            discharge_a=rng.choice([rng.uniform(0.0, 250.0), 0.0]),
            charge_a=rng.uniform(0.0, 40.0), discharge_w=rng.uniform(0.0, 90e3),
            charge_w=rng.uniform(0.0, 20e3), reason=rng.randint(0, 20),
            motor_rms_a=[rng.uniform(0.0, 250.0) for _ in range(2)],
            motor_reason=[rng.randint(0, 20) for _ in range(2)],
            inverter_dc_a=[rng.uniform(0.0, 150.0) for _ in range(2)],
            inverter_dc_brake_a=[rng.uniform(0.0, 30.0) for _ in range(2)],
            inverter_ac_peak_a=[rng.uniform(0.0, 400.0) for _ in range(2)],
            inverter_ac_brake_peak_a=[rng.uniform(0.0, 400.0) for _ in range(2)])
        t_req = rng.uniform(-150.0, 250.0)
        v = rng.choice([0.0, rng.uniform(0.0, 40.0), 1e-9])
        e, r = rng.uniform(400.0, 600.0), rng.uniform(0.05, 0.4)
        winding = [rng.uniform(20.0, 140.0) for _ in range(2)]
        reason = rng.randint(0, 20)
        want = _reference_drive(pt, t_req, v, e, r, lim, winding, reason)
        pt.drive(t_req, v, _FixedPack(e, r), lim, winding, reason)
        got = (pt.torque_nm, pt.p_dc_w, pt.i_dc_a, pt.i_rms_a, pt.loss_w,
               [float(c) for c in pt.cut], [pt.pack_current_a, pt.iron_loss_w, pt.speed_rpm])
        assert [list(x) for x in got] == [list(x) for x in want]


def test_limit_decoder_skip_gives_the_values_of_decoding_every_frame(settings: Settings) -> None:
    import can

    from sim_harness.sim.powertrain import LimitDecoder

    db = load_settings_dbc(settings)
    fast, full = LimitDecoder(settings, db), LimitDecoder(settings, db)
    keys = list(fast._handlers)
    rng = random.Random(2)
    payload = {key: bytes(rng.randrange(256) for _ in range(h[4]))
               for key, h in fast._handlers.items()}
    for _ in range(600):
        frames = []
        for key in rng.sample(keys, 4):
            data = bytearray(payload[key])
            j = rng.randrange(len(data))
            data[j] ^= 1 << rng.randrange(8) if rng.random() < 0.5 else 0
            payload[key] = bytes(data)
            frames.append(can.Message(arbitration_id=key & 0x7FFFFFFF,
                                      is_extended_id=bool(key >> 31), data=data))
        fast.update(frames)
        full._last.clear()  # decode everything
        full.update(frames)
        assert fast.limits == full.limits
    # the counter and CRC bits are not signal bits of the decoded set
    power = db.get_message_by_name("PowerLimits")
    assert fast._handlers[power.frame_id][3] == (1 << 52) - 1


@pytest.mark.parametrize("name", ["BMS_PackState", "BMS_Limits", "BMS_CellVoltages",
                                  "VehicleSensors", "ERPM_Duty_InputVoltage", "AC_DC_Current",
                                  "Temperatures_Fault", "PowerLimits"])
def test_struct_encoder_is_the_compiled_encoder(settings: Settings, name: str) -> None:
    from controller.can_codec import compile_encoder
    from sim_harness.sim.struct_encoder import compile_struct_encoder

    db = load_settings_dbc(settings)
    m = db.get_message_by_name(name)
    order = [s.name for s in m.signals]
    const = {order[-1]: 1.0}
    varying = order[:-1]
    enc = compile_struct_encoder(m, varying, const)
    ref = compile_encoder(m, order)
    # PowerLimits has 11-bit fields: the compiled encoder is used (same bytes all the same)
    assert (enc.__name__ == "fallback") == (name == "PowerLimits")
    rng = random.Random(name)
    for _ in range(3000):
        values = []
        for s in m.signals[:-1]:
            assert s.minimum is not None and s.maximum is not None
            lo, hi = float(s.minimum), float(s.maximum)
            span = hi - lo
            values.append(rng.choice([rng.uniform(lo - 0.1 * span, hi + 0.1 * span),
                                      round(rng.uniform(lo, hi) / s.scale) * s.scale
                                      + 0.5 * s.scale, math.nan]))
        assert enc(*values) == ref([*values, 1.0])


def test_stage_times_leave_the_run_unchanged(
        settings: Settings, sim: SimSettings, tmp_path: Path) -> None:
    from sim_harness.sim.run import WALL_CLOCK_KEYS, RunOptions, run_closed_loop
    from sim_harness.sim.stage_times import STAGES

    plain = run_closed_loop(settings, sim, tmp_path / "a",
                            RunOptions(duration_s=3.0, progress=False))
    timed = run_closed_loop(settings, sim, tmp_path / "b",
                            RunOptions(duration_s=3.0, progress=False, stage_times=True))
    assert (tmp_path / "a" / "can.log").read_bytes() == (tmp_path / "b" / "can.log").read_bytes()
    assert plain.rows == timed.rows
    assert {k: v for k, v in plain.summary.items() if k not in WALL_CLOCK_KEYS} == \
        {k: v for k, v in timed.summary.items() if k not in WALL_CLOCK_KEYS}
    stages = timed.summary["tick_stage_cpu_us"]
    assert "tick_stage_cpu_us" not in plain.summary
    assert set(STAGES) <= set(stages) and all(stages[s] > 0.0 for s in STAGES)
    assert stages["total"] >= sum(stages[s] for s in STAGES)
