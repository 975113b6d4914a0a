"""Plant simulator pieces: config validation, frame encoding, track profile, limit obedience."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from controller.config.settings import Settings
from controller.errors import ConfigError
from controller.runtime.dbc import load_settings_dbc
from sim_harness.frames import FrameFactory
from sim_harness.sim.config import SimSettings, load_sim_settings
from sim_harness.sim.plant import Plant
from sim_harness.sim.powertrain import PlantLimits
from sim_harness.sim.sensors import Encoder
from sim_harness.sim.track import build_track
from tests.conftest import REPO
from tests.sim_fixtures import SIM_CONFIG

VEHICLE_FILE = REPO / "config" / "vehicles" / "et17_vehicle.toml"


def _sim_text() -> str:
    """The default sim config with its vehicle file as an absolute path (for copies in tmp)."""
    return SIM_CONFIG.read_text(encoding="utf-8").replace(
        '"../vehicles/et17_vehicle.toml"', f'"{VEHICLE_FILE.as_posix()}"')


def test_unknown_key_is_one_line_config_error(tmp_path: Path) -> None:
    text = _sim_text().replace("[vehicle]\n", "[vehicle]\nmass_lb = 1\n")
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"unknown key 'vehicle.mass_lb'") as exc:
        load_sim_settings(p)
    assert "\n" not in str(exc.value)


def test_missing_file_and_bad_range(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_sim_settings(tmp_path / "nope.toml")
    text = _sim_text()
    p = tmp_path / "bad.toml"
    p.write_text(text.replace("max_brake_decel_mps2 = 12.0", "max_brake_decel_mps2 = -3.0"),
                 encoding="utf-8")
    with pytest.raises(ConfigError, match=r"vehicle.max_brake_decel_mps2"):
        load_sim_settings(p)


def test_vehicle_values_come_from_the_vehicle_file(tmp_path: Path) -> None:
    import tomllib
    sim = load_sim_settings(SIM_CONFIG)
    vfile = tomllib.loads(VEHICLE_FILE.read_text(encoding="utf-8"))
    assert sim.vehicle.mass_kg == vfile["mass"]["mass_with_driver_kg"]
    assert sim.vehicle.road_load_c_n_per_mps2 == vfile["aero"]["road_load_c_n_per_mps2"]
    text = _sim_text()
    p = tmp_path / "twice.toml"  # a value in both places is refused
    p.write_text(text.replace("max_brake_decel_mps2 = 12.0",
                              "max_brake_decel_mps2 = 12.0\nmass_kg = 300.0"), encoding="utf-8")
    with pytest.raises(ConfigError, match="one place only"):
        load_sim_settings(p)
    p.write_text(text.replace(f'parameters_file = "{VEHICLE_FILE.as_posix()}"', ""),
                 encoding="utf-8")
    with pytest.raises(ConfigError, match=r"missing key 'vehicle\.mass_kg'"):
        load_sim_settings(p)


def test_encoder_matches_frame_factory(settings: Settings) -> None:
    db = load_settings_dbc(settings)
    ff = FrameFactory(settings, db)
    rng = np.random.default_rng(3)
    node = settings.inverters[1].node_id
    for _ in range(50):
        i, v, soc = rng.uniform(-200, 400), rng.uniform(300, 620), rng.uniform(0, 100)
        ref = ff.bms_pack_state(1.0, i, v, soc)
        enc = Encoder(db, "BMS_PackState")
        assert bytes(enc.payload((i, v, soc, 1.0, 0.0))) == bytes(ref.data)
        assert enc.frame_id == ref.arbitration_id
        a, d = rng.uniform(-300, 300), rng.uniform(-150, 150)
        ref = ff.inverter_current(1.0, settings.inverters[1].name, a, d)
        enc = Encoder(db, "AC_DC_Current", node)
        assert (bytes(enc.payload((a, d))), enc.frame_id, enc.is_extended) == \
            (bytes(ref.data), ref.arbitration_id, ref.is_extended_id)
        lo, hi = rng.uniform(2.5, 3.6), rng.uniform(3.6, 4.2)
        ref = ff.bms_cell_voltages(1.0, lo, hi)
        enc = Encoder(db, "BMS_CellVoltages")
        assert bytes(enc.payload((lo, hi, 0.5 * (lo + hi), 0.0))) == bytes(ref.data)


def test_speed_profile_respects_acceleration_limits(sim: SimSettings) -> None:
    tr = build_track(sim.track)
    v, k, ds = tr.speed_profile_mps, tr.curvature_per_m, tr.ds_m
    assert 900.0 < tr.length_m < 1200.0
    assert np.all(v * v * np.abs(k) <= sim.track.lateral_accel_mps2 * (1 + 1e-9))
    dv2 = np.diff(np.concatenate([v, v[:1]]) ** 2) / (2 * ds)
    assert dv2.max() <= sim.track.accel_mps2 + 1e-6
    assert dv2.min() >= -sim.track.brake_mps2 - 1e-6
    assert v.min() < 0.6 * v.max()  # corners really slow the car


def test_powertrain_obeys_every_limit(settings: Settings, sim: SimSettings) -> None:
    db = load_settings_dbc(settings)
    plant = Plant(settings, db, sim, seed=5)
    pt, pack = plant.powertrain, plant.pack
    rng = np.random.default_rng(11)
    n = plant.n
    for _ in range(400):
        lim = PlantLimits(
            discharge_a=rng.uniform(0, 200), charge_a=rng.uniform(0, 50),
            discharge_w=rng.uniform(0, 100e3), charge_w=rng.uniform(0, 30e3),
            reason=3, status=0, motor_rms_a=list(rng.uniform(0, 220, n)),
            motor_reason=[9] * n, inverter_dc_a=list(rng.uniform(0, 120, n)),
            inverter_dc_brake_a=list(rng.uniform(0, 30, n)),
            inverter_ac_peak_a=list(rng.uniform(0, 300, n)),
            inverter_ac_brake_peak_a=list(rng.uniform(0, 300, n)))
        t_req = rng.uniform(-60, 120)
        v = rng.uniform(0, 30)
        pt.drive(t_req, v, pack, lim, [60.0] * n, 4)
        e, r = pack.emf_and_resistance()
        volt = e - r * pt.pack_current_a
        assert pt.pack_current_a <= lim.discharge_a + 1e-6
        assert -pt.pack_current_a <= lim.charge_a + 1e-6
        assert pt.pack_current_a * volt <= lim.discharge_w + 1e-3
        assert -pt.pack_current_a * volt <= lim.charge_w + 1e-3
        for m in range(n):
            assert pt.i_rms_a[m] <= lim.motor_rms_a[m] + 1e-9
            ac = lim.inverter_ac_peak_a[m] if t_req >= 0 else lim.inverter_ac_brake_peak_a[m]
            assert pt.i_rms_a[m] <= ac * pt.peak_to_rms + 1e-9
            assert pt.i_dc_a[m] <= lim.inverter_dc_a[m] + 1e-6
            assert -pt.i_dc_a[m] <= lim.inverter_dc_brake_a[m] + 1e-6
            assert abs(pt.torque_nm[m]) <= abs(t_req) + 1e-9
            # never the other way, except the little braking torque that covers the iron loss
            # when the DC limit is below it (the DC power must stay <= the limit)
            assert pt.torque_nm[m] * math.copysign(1.0, t_req) >= -2.0


def test_truth_pack_differs_from_controller_table(settings: Settings, sim: SimSettings) -> None:
    db = load_settings_dbc(settings)
    plant = Plant(settings, db, sim, seed=5)
    truth = plant.pack.params
    from controller.battery.params import load_cell_parameters
    table = load_cell_parameters(settings.resolve(settings.battery.cell_params))
    assert truth.capacity_ah(25.0) == pytest.approx(table.capacity_ah(25.0)
                                                     * sim.battery.capacity_scale)
    assert truth.r0_ohm(0.5, 25.0) == pytest.approx(table.r0_ohm(0.5, 25.0)
                                                    * sim.battery.r0_scale)
    p = plant.pack
    assert p.cell_v_min < p.cell_v_max  # spread between groups
    assert p.resistance_factor.sum() == pytest.approx(settings.battery.n_series)
    # without spread every group is the mean cell
    flat = dataclasses.replace(sim, battery=dataclasses.replace(
        sim.battery, capacity_spread_sigma=0.0, resistance_spread_sigma=0.0,
        soc_spread_sigma=0.0, cooling_spread_sigma=0.0))
    p2 = Plant(settings, db, flat, seed=5).pack
    assert p2.cell_v_max - p2.cell_v_min < 1e-9
    assert p2.voltage_v == pytest.approx(settings.battery.n_series * p2.cell_v_min, rel=1e-9)
