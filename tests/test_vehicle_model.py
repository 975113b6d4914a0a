"""Vehicle model physics, parameter files, range estimator and the margin rule."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from controller.errors import ConfigError, DataError
from controller.vehicle.params import (
    load_vehicle_parameters,
    save_vehicle_parameters,
)
from controller.vehicle.range_estimator import RangeEstimator
from sim_harness.vehicle.dynamics import (
    LongitudinalModel,
    battery_power_for_wheel_w,
    road_load_force_n,
    wheel_power_w,
)
from sim_harness.vehicle.margin_rule import first_order_margin
from sim_harness.vehicle.synthetic import TRUE, TRUE_FULL


def test_coastdown_deceleration_matches_road_load() -> None:
    p = replace(TRUE, road_load_b_n_per_mps=2.0)
    model = LongitudinalModel(p, 25.0)
    v0 = model.speed_mps
    dt = 0.01
    model.step(dt, 0.0)
    decel = (v0 - model.speed_mps) / dt
    expected = (p.road_load_a_n + 2.0 * v0 + p.road_load_c_n_per_mps2 * v0**2) / (
        p.equivalent_mass_kg)
    assert decel == pytest.approx(expected, rel=1e-3)


def test_energy_balance_over_a_run() -> None:
    """½ M v² + ∫ v F dt = ∫ η P dt (explicit Euler in E: exact up to the step's own rounding)."""
    model = LongitudinalModel(TRUE, 0.0)
    dt = 0.1
    work_in = dissipated = 0.0
    for k in range(3000):
        power = 30e3 if k < 1500 else 0.0
        v = model.speed_mps
        dissipated += dt * v * road_load_force_n(TRUE, v, 20.0)
        work_in += dt * wheel_power_w(TRUE, power, 0.0)
        model.step(dt, power)
    kinetic = 0.5 * TRUE.equivalent_mass_kg * model.speed_mps**2
    assert kinetic + dissipated == pytest.approx(work_in, rel=1e-9)


def test_steady_speed_where_power_meets_road_load() -> None:
    model = LongitudinalModel(TRUE, 0.0)
    for _ in range(20000):
        model.step(0.1, 10e3)
    v = model.speed_mps
    assert TRUE.drive_efficiency * 10e3 == pytest.approx(
        v * road_load_force_n(TRUE, v, 20.0), rel=1e-3)


def test_grade_and_hold_and_no_rollback() -> None:
    up = replace(TRUE, use_grade=True)
    flat = LongitudinalModel(up, 10.0)
    hill = LongitudinalModel(up, 10.0)
    for _ in range(10):
        flat.step(0.1, 5e3, grade_sin=0.0)
        hill.step(0.1, 5e3, grade_sin=0.05)
    assert hill.speed_mps < flat.speed_mps
    held = LongitudinalModel(up, 0.0)
    held.step(0.1, 20e3, hold=True)
    assert held.speed_mps == 0.0
    steep = LongitudinalModel(up, 0.5)
    for _ in range(50):
        steep.step(0.1, 0.0, grade_sin=0.2)
    assert steep.speed_mps == 0.0


def test_wheel_power_regen_and_aux_and_inverse() -> None:
    p = TRUE_FULL
    assert wheel_power_w(p, 10_400.0, 0.0) == pytest.approx(0.85 * 10_000.0)
    assert wheel_power_w(p, -5_000.0 + 400.0, 0.0) == pytest.approx(-5_000.0 / 0.75)
    assert wheel_power_w(p, 2_400.0, 2_000.0) == pytest.approx(0.0)
    for wheel in (-8000.0, 0.0, 12000.0):
        batt = battery_power_for_wheel_w(p, wheel, 700.0)
        assert wheel_power_w(p, batt, 700.0) == pytest.approx(wheel)
    # the single efficiency of Falai et al. (2022) applies η to both signs
    assert wheel_power_w(TRUE, -1000.0, 0.0) == pytest.approx(-850.0)


def test_temperature_road_load() -> None:
    p = replace(TRUE, rolling_temp_coeff_per_k=0.01, air_density_temperature=True)
    warm = road_load_force_n(p, 20.0, 20.0)
    cold = road_load_force_n(p, 20.0, 0.0)
    expected = 150.0 * 1.2 + 0.4 * 400.0 * 293.15 / 273.15
    assert cold == pytest.approx(expected)
    assert warm == pytest.approx(150.0 + 160.0)


def test_parameter_file_round_trip_and_bad_files(tmp_path: pytest.TempPathFactory) -> None:
    path = tmp_path / "v.json"  # type: ignore[operator]
    save_vehicle_parameters(TRUE_FULL, path)
    assert load_vehicle_parameters(path) == TRUE_FULL
    data = json.loads(path.read_text())
    data["drive_efficiency"] = "high"
    path.write_text(json.dumps(data))
    with pytest.raises(DataError, match="key 'drive_efficiency' must be a number, got str 'high'"):
        load_vehicle_parameters(path)
    data["drive_efficiency"] = -0.5
    path.write_text(json.dumps(data))
    with pytest.raises(DataError, match="drive_efficiency"):
        load_vehicle_parameters(path)
    del data["mass_kg"]
    path.write_text(json.dumps(data))
    with pytest.raises(DataError, match="missing key 'mass_kg'"):
        load_vehicle_parameters(path)
    path.write_text("{not json")
    with pytest.raises(DataError, match="not JSON"):
        load_vehicle_parameters(path)
    with pytest.raises(DataError, match="cannot read"):
        load_vehicle_parameters(tmp_path / "absent.json")  # type: ignore[operator]


def test_range_estimator_constant_drive() -> None:
    est = RangeEstimator(lap_length_m=1000.0, race_distance_m=22_000.0, window_m=1000.0,
                         prior_wh_per_km=50.0, prior_speed_mps=10.0)
    pack_wh = 7000.0
    for _ in range(40_000):  # 400 s at 20 m/s, 18 kW: the prior's weight is e^(−8)
        est.update(0.01, 18_000.0, 20.0, 0.6, 0.1, pack_wh)
    assert est.energy_per_distance_wh_per_km == pytest.approx(18_000.0 / 20.0 / 3.6, rel=0.01)
    assert est.usable_energy_wh == pytest.approx(0.5 * pack_wh)
    assert est.remaining_range_km == pytest.approx(3500.0 / 250.0, rel=0.01)
    assert est.remaining_laps == pytest.approx(est.remaining_range_km, rel=1e-9)
    assert est.distance_m == pytest.approx(8000.0)
    time_left_s = (22_000.0 - 8000.0) / 20.0
    assert est.sustainable_power_w == pytest.approx(3500.0 * 3600.0 / time_left_s, rel=0.01)
    no_race = RangeEstimator(lap_length_m=1000.0)
    no_race.update(0.01, 1000.0, 10.0, 0.5, 0.1, 1000.0)
    assert math.isnan(no_race.sustainable_power_w)
    below = RangeEstimator(lap_length_m=1000.0)
    below.update(0.01, 1000.0, 10.0, 0.05, 0.1, 1000.0)
    assert below.remaining_range_km == 0.0


def test_range_estimator_rejects_bad_config() -> None:
    with pytest.raises(ConfigError, match="lap_length_m"):
        RangeEstimator(lap_length_m=0.0)
    with pytest.raises(ConfigError, match="race_distance_m"):
        RangeEstimator(lap_length_m=1000.0, race_distance_m=-1.0)


def test_margin_rule_reproduces_quilici_2026_table_4() -> None:
    r = first_order_margin(14.5, 43.1, 1791.95, 0.08)
    assert round(r.avg_power_kw, 1) == 15.7
    assert round(100 * r.speed_gain_fraction, 1) == 2.6
    assert round(r.avg_speed_kmh, 1) == 44.2
    assert r.endurance_time_s == pytest.approx(1745.36, abs=0.05)
    assert r.speed_gain_first_order_fraction == pytest.approx(0.08 / 3)
    assert r.time_gain_s == pytest.approx(-46.6, abs=0.1)


def test_margin_rule_bad_input() -> None:
    from controller.errors import InputError

    with pytest.raises(InputError, match="avg_power_kw"):
        first_order_margin(0.0, 43.1, 1791.95, 0.08)
    with pytest.raises(InputError, match="power_gain_fraction"):
        first_order_margin(14.5, 43.1, 1791.95, -2.0)


def test_vehicle_file_version_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "v.json"
    save_vehicle_parameters(TRUE_FULL, path)
    data = json.loads(path.read_text())
    data["format"] = data.pop("format_version")
    path.write_text(json.dumps(data))
    assert load_vehicle_parameters(path) == TRUE_FULL
    assert "read as format_version = 1" in capsys.readouterr().err
    data["format_version"] = 7
    del data["format"]
    path.write_text(json.dumps(data))
    with pytest.raises(DataError, match=r"v.json: key 'format_version' = 7 is not supported"):
        load_vehicle_parameters(path)
