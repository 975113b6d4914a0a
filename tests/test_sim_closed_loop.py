"""Closed-loop runs: limits obeyed (checked from the CAN log), replay exactness, determinism,
SoC floor and temperature bounds under stress starts. Short runs keep the suite fast."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, cast

import can
import pytest

from controller.config.settings import Settings
from controller.errors import InputError
from controller.limits.reasons import Reason
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from controller.runtime.motor_estimator import HEALTH_TOLERANCE_K
from sim_harness.replay.engine import replay_stepped
from sim_harness.sim.command import run_endurance
from sim_harness.sim.config import SimSettings
from sim_harness.sim.run import (
    COLUMNS,
    WALL_CLOCK_KEYS,
    RunOptions,
    RunResult,
    run_closed_loop,
)
from tests.conftest import CONFIG_ET17 as CONFIG
from tests.sim_fixtures import SIM_CONFIG

TOL_A = 0.01  # float rounding of the DC-link solution [A]


@pytest.fixture(scope="module")
def one_lap(settings: Settings, sim: SimSettings,
            tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """One race lap from a standing start (no system-check lap: keeps the suite fast)."""
    out = tmp_path_factory.mktemp("one_lap")
    quick = dataclasses.replace(sim, scenario=dataclasses.replace(sim.scenario, check_laps=0))
    return run_closed_loop(settings, quick, out,
                           RunOptions(laps=1, progress=False, csv_every_n_ticks=1))


def _col(rows: list[tuple[float, ...]], name: str) -> list[float]:
    i = COLUMNS.index(name)
    return [r[i] for r in rows]


def _published(log: Path, settings: Any) -> dict[int, tuple[float, float, list[float]]]:
    """Limits the controller sent, by tick time in µs: (DCL, CCL, motor RMS limits)."""
    db = load_settings_dbc(settings)
    pm, mm = db.get_message_by_name("PowerLimits"), db.get_message_by_name("MotorLimits")
    names = [u.name for u in settings.motor.units]
    power: dict[int, tuple[float, float]] = {}
    motor: dict[int, list[float]] = {}
    for msg in can.LogReader(str(log)):
        if msg.is_extended_id:
            continue
        key = round(msg.timestamp * 1e6)
        if msg.arbitration_id == pm.frame_id:
            d = cast(dict[str, Any], pm.decode(bytes(msg.data)))
            power[key] = (float(d["DischargeCurrentLimit"]), float(d["ChargeCurrentLimit"]))
        elif msg.arbitration_id == mm.frame_id:
            d = cast(dict[str, Any], mm.decode(bytes(msg.data)))
            motor[key] = [float(d[f"MotorCurrentLimit{n}"]) for n in names]
    return {k: (*power[k], motor[k]) for k in power}


def test_one_lap_complete_and_summary_keys(one_lap: RunResult) -> None:
    s = one_lap.summary
    for key in ("total_time_s", "lap_times_s", "energy_used_kwh", "min_soc_pct",
                "max_winding_temp_c", "max_cell_temp_c", "time_limited_s", "overruns",
                "sim_speed_x_realtime"):
        assert key in s
    assert s["finished"] and s["laps_completed"] == 1
    assert len(s["lap_times_s"]) == 1 and 40.0 < s["lap_times_s"][0] < 150.0
    assert 0.0 < s["energy_used_kwh"] < 1.0
    assert s["distance_km"] == pytest.approx(s["track_length_m"] / 1000.0, abs=0.05)
    assert s["controller_faults"] <= 2  # the EKF's first tick(s) only


def test_car_never_draws_more_than_published(one_lap: RunResult, settings: Settings) -> None:
    """Current in (t_k, t_k+1] vs the limits in the PowerLimits/MotorLimits frames sent at t_k."""
    assert one_lap.can_log is not None
    pub = _published(one_lap.can_log, settings)
    period_us = round(settings.loop.period_s * 1e6)
    rows = one_lap.rows
    t, i = _col(rows, "t_s"), _col(rows, "pack_current_a")
    i_rl, i_rr = _col(rows, "i_rms_rl_a"), _col(rows, "i_rms_rr_a")
    checked = binding = 0
    for k in range(len(rows)):
        key = round(t[k] * 1e6) - period_us
        dcl, ccl, motor = pub[key]
        assert i[k] <= dcl + TOL_A, f"t={t[k]}: {i[k]} A > published {dcl} A"
        assert -i[k] <= ccl + TOL_A, f"t={t[k]}: charge {-i[k]} A > published {ccl} A"
        assert i_rl[k] <= motor[0] + TOL_A and i_rr[k] <= motor[-1] + TOL_A
        checked += 1
        binding += (abs(-i[k] - ccl) < 0.5 and ccl > 0) or abs(i_rl[k] - motor[0]) < 0.5
    assert checked > 5_000
    assert binding > 100  # the limits really bind in these laps (the check is not vacuous)
    cut = _col(rows, "cut")
    assert sum(1 for c in cut if c >= 0) > 100


def test_replay_of_can_log_reproduces_outputs_exactly(
        one_lap: RunResult, settings: Settings) -> None:
    assert one_lap.can_log is not None
    frames = list(can.LogReader(str(one_lap.can_log)))
    logged = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in frames
              if not m.is_rx]
    assert len(logged) > 10_000  # PowerLimits + MotorLimits every tick, DTI commands on change
    replayed: list[tuple[float, int, bytes]] = []
    controller = Controller(settings, load_settings_dbc(settings))
    replay_stepped(controller, iter(frames), lambda m: replayed.append(
        (round(m.timestamp, 6), m.arbitration_id, bytes(m.data))))
    assert len(replayed) == len(logged)
    first_bad = next((j for j, (a, b) in enumerate(zip(replayed, logged, strict=True))
                      if a != b), None)
    assert first_bad is None, f"first mismatch at output frame {first_bad}"


def test_powerctl_replay_of_the_log_writes_the_same_frames(one_lap: RunResult, tmp_path: Path
                                                           ) -> None:
    """`powerctl replay` (stepped, the default) on the run's can.log: same frames, same text."""
    import argparse

    from sim_harness.replay.command import COMMAND

    assert one_lap.can_log is not None
    out = tmp_path / "replayed.log"
    p = argparse.ArgumentParser()
    COMMAND.add_arguments(p)
    args = p.parse_args([str(one_lap.can_log), "--config", str(CONFIG), "--out", str(out)])
    assert COMMAND.run(args) == 0
    sent = [ln for ln in one_lap.can_log.read_text().splitlines() if ln.endswith(" T")]
    assert out.read_text().splitlines() == sent


def test_same_seed_same_summary_and_log(
        settings: Settings, sim: SimSettings, tmp_path: Path) -> None:
    def run(seed: int, name: str) -> tuple[dict[str, Any], bytes]:
        out = tmp_path / name
        s = run_endurance(CONFIG, SIM_CONFIG, out, seed=seed, duration_s=15.0, plots=False,
                          progress=False)
        assert s == json.loads((out / "summary.json").read_text())
        return ({k: v for k, v in s.items() if k not in WALL_CLOCK_KEYS},
                (out / "can.log").read_bytes() + (out / "signals.csv").read_bytes())

    a, log_a = run(7, "a")
    b, log_b = run(7, "b")
    _, log_c = run(8, "c")
    assert a == b
    assert log_a == log_b
    assert log_c != log_a  # another seed: other noise and spreads


def _race(sim: Any) -> Any:
    """No system-check lap: the stress runs start at race pace."""
    return dataclasses.replace(sim, scenario=dataclasses.replace(sim.scenario, check_laps=0))


def test_soc_floor_holds_from_a_low_start(settings: Settings, sim: SimSettings) -> None:
    floor = settings.battery.soc_min_fraction
    low = _race(dataclasses.replace(sim, battery=dataclasses.replace(
        sim.battery, initial_soc_fraction=floor + 0.02)))
    r = run_closed_loop(settings, low, None, RunOptions(duration_s=60.0, progress=False))
    # the floor binds (the car is slowed down) ...
    assert r.summary["time_limited_s"].get("SOC_MIN", 0.0) > 5.0
    # ... and holds within the SoC estimate's error (a plant ignoring the limits ends at ~8.7 %)
    assert r.summary["min_soc_pct"] >= 100 * floor - 0.5


def _ignore_motor_limits(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make the plant's inverters ignore MotorLimits / SetMaxAc (a broken plant)."""
    from sim_harness.sim import powertrain

    orig = powertrain.LimitDecoder.update

    def update(self: powertrain.LimitDecoder, frames: list[can.Message]) -> None:
        orig(self, frames)
        lim = self.limits
        for k in range(len(lim.motor_rms_a)):
            lim.motor_rms_a[k] = lim.inverter_ac_peak_a[k] = 1e4
            lim.inverter_ac_brake_peak_a[k] = 1e4

    monkeypatch.setattr(powertrain.LimitDecoder, "update", update)


def test_hot_motor_stays_within_its_bound(
        settings: Settings, sim: SimSettings, monkeypatch: pytest.MonkeyPatch) -> None:
    t0 = settings.motor.t_max_c - 5.0
    hot_sim = _race(dataclasses.replace(
        sim, motor_thermal=dataclasses.replace(sim.motor_thermal, initial_temp_c=t0),
        coolant=dataclasses.replace(sim.coolant, initial_temp_c=60.0)))
    hot_settings = dataclasses.replace(settings, motor=dataclasses.replace(
        settings.motor, initial_temp_c=t0))
    r = run_closed_loop(hot_settings, hot_sim, None,
                        RunOptions(duration_s=60.0, progress=False, csv_every_n_ticks=1))
    assert float(Reason.MOTOR_THERMAL) in set(_col(r.rows, "motor_reason_rl"))
    assert r.summary["time_limited_s"].get("MOTOR_THERMAL", 0.0) > 5.0
    obeyed = r.summary["max_winding_temp_c"]
    assert obeyed <= settings.motor.t_max_c + HEALTH_TOLERANCE_K
    # the limit is what keeps the truth winding down: without it the same run gets hotter
    _ignore_motor_limits(monkeypatch)
    broken = run_closed_loop(hot_settings, hot_sim, None,
                             RunOptions(duration_s=60.0, progress=False))
    assert broken.summary["time_limited_s"].get("MOTOR_THERMAL", 0.0) == 0.0
    assert broken.summary["max_winding_temp_c"] > obeyed + 2.0


def test_hot_cells_stay_within_their_bound(settings: Settings, sim: SimSettings) -> None:
    # mean cell 48 °C: with the cooling spread the hottest group starts near 57 °C (derating)
    hot = _race(dataclasses.replace(sim, battery=dataclasses.replace(sim.battery,
                                                                     initial_temp_c=48.0)))
    r = run_closed_loop(settings, hot, None,
                        RunOptions(duration_s=60.0, progress=False, csv_every_n_ticks=1))
    assert float(Reason.CELL_TEMPERATURE) in set(_col(r.rows, "reason"))
    assert r.summary["time_limited_s"].get("CELL_TEMPERATURE", 0.0) > 1.0
    t_zero = max(p.temp_c for p in settings.limits.derating if p.fraction == 0.0)
    # stated tolerance: the BMS reports 1 °C steps, plus sensor noise
    assert r.summary["max_cell_temp_c"] <= t_zero + 2.0


def test_bad_cli_values_are_input_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="--laps"):
        run_endurance(CONFIG, SIM_CONFIG, tmp_path, laps=0)
    with pytest.raises(InputError, match="--duration"):
        run_endurance(CONFIG, SIM_CONFIG, tmp_path, duration_s=-1.0)
    with pytest.raises(InputError, match="not found"):
        run_endurance(CONFIG, tmp_path / "missing.toml", tmp_path)
