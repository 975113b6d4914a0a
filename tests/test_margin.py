"""Endurance margin study: scaling search with known answers, the full-model
trace, the simulator/replay loaders and the CLI's bad-input one-liners."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D
from controller.cli import main as powerctl
from controller.thermal.lptn import BoundaryLink, ThermalNetwork
from controller.vehicle.params import VehicleParameters
from sim_harness.margin.constraints import Outcome, PackSetup, evaluate
from sim_harness.margin.lap_model import first_order_profile, scaled_trace
from sim_harness.margin.record import EnduranceRecord, load_record
from sim_harness.margin.study import Limits, find_binding_scale, run_study
from sim_harness.vehicle.margin_rule import first_order_margin

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "et17.toml"

# flat-OCV, (almost) resistance-free pack: I = P / V exactly, so SoC is linear in the scale
V_PACK = 500.0
Q_AH = 10.0
SOC0 = 0.9
# one-node motor: T_ss = T_c + R I² / G, time constant C / G = 20 s (a 2000 s record settles)
R_OHM = 0.01
G_W_K = 5.0
C_J_K = 100.0
T_COOL = 40.0


def flat_pack() -> PackSetup:
    grid = [0.0, 0.5, 1.0]
    def table(v: float) -> Table2D:
        return Table2D(grid, [25.0], np.full((3, 1), v))
    cell = CellParameters(
        name="flat", chemistry="test", n_rc=1, capacity_ah=Table1D([25.0], [Q_AH]),
        ocv_v=table(V_PACK), r0_ohm=table(1e-9), r_rc_ohm=(table(1e-9),),
        tau_rc_s=(table(10.0),), voltage_min_v=1.0, voltage_max_v=1000.0,
        max_discharge_current_a=1e4, max_charge_current_a=1e4, provenance={"source": "test",
                                                                 "method": "synthetic flat pack"})
    return PackSetup(cell, SOC0)


def one_node() -> ThermalNetwork:
    return ThermalNetwork(
        node_names=("winding",), capacitance_j_k=(C_J_K,), links=(),
        boundary_names=("coolant",), boundary_links=(BoundaryLink(0, 0, G_W_K),),
        loss_share=(1.0,), resistance_ref_ohm=R_OHM, resistance_ref_temp_c=20.0,
        alpha_per_k=0.0, sensor_node="winding")


def constant_record(power_w: float, i_rms_a: float, duration_s: float = 2000.0,
                    speed_mps: float = 15.0) -> EnduranceRecord:
    t = np.arange(0.0, duration_s, 0.1)
    n = t.size
    return EnduranceRecord(
        source="synthetic", kind="replay", time_s=t, speed_mps=np.full(n, speed_mps),
        pack_current_a=np.full(n, power_w / V_PACK), pack_voltage_v=np.full(n, V_PACK),
        motor_rms_a=np.full((2, n), i_rms_a), coolant_c=np.full((2, n), T_COOL),
        cell_temp_c=np.full(n, 25.0), soc_pct=np.full(n, 100 * SOC0),
        motor_temp_c=np.full(n, T_COOL), in_race=np.ones(n, dtype=bool),
        motor_names=("RL", "RR"))


LIMITS = Limits(soc_min_fraction=0.10, motor_temp_max_c=100.0)


def outcome_fn(rec: EnduranceRecord) -> Callable[[float], Outcome]:
    return lambda k: evaluate(first_order_profile(rec, k), flat_pack(), one_node(), T_COOL)


def test_seed_first_order_rule() -> None:
    r = first_order_margin(14.5, 43.1, 1791.95, 0.08)
    assert round(r.avg_power_kw, 1) == 15.7
    assert round(100 * r.speed_gain_fraction, 1) == 2.6
    assert abs(r.endurance_time_s - 1745.36) < 0.05


def test_bisection_finds_known_threshold() -> None:
    def outcome(k: float) -> Outcome:
        return Outcome(soc_min_fraction=0.5 - 0.2 * k, motor_temp_max_c=60.0 + 10.0 * k,
                       pack_current_peak_a=0.0, energy_kwh=0.0)
    res = find_binding_scale(outcome, LIMITS)
    assert res.binding == "SoC_min" and abs(res.scale - 2.0) < 2e-3   # 0.5 − 0.2 k = 0.1
    res = find_binding_scale(outcome, Limits(0.0, 80.0))
    assert res.binding == "T_max" and abs(res.scale - 2.0) < 2e-3     # 60 + 10 k = 80


def test_soc_binding_known_answer() -> None:
    # SoC drop = k P T / (V Q 3600): reaches 0.1 at k* = (0.9 − 0.1) V Q 3600 / (P T)
    power, duration = 8000.0, 2000.0
    rec = constant_record(power, i_rms_a=10.0, duration_s=duration)
    k_expected = (SOC0 - 0.10) * V_PACK * Q_AH * 3600.0 / (power * duration)   # 1.8
    res = find_binding_scale(outcome_fn(rec), LIMITS)
    assert res.binding == "SoC_min"
    assert res.scale == pytest.approx(k_expected, rel=0.01)


def test_thermal_binding_known_answer() -> None:
    # steady state T_c + R (k I)² / G = 100 °C → k* = √((100 − T_c) G / R) / I
    i0 = 100.0
    rec = constant_record(1000.0, i_rms_a=i0)
    k_expected = math.sqrt((100.0 - T_COOL) * G_W_K / R_OHM) / i0              # 1.732
    res = find_binding_scale(outcome_fn(rec), LIMITS)
    assert res.binding == "T_max"
    assert res.scale == pytest.approx(k_expected, rel=0.01)


def lap_record(laps: int = 5) -> tuple[EnduranceRecord, VehicleParameters]:
    """Accelerate on full power, brake for a corner, repeat — generated with the controller's
    longitudinal model (so the full-model trace at ×1 must reproduce it)."""
    from sim_harness.vehicle.dynamics import LongitudinalModel

    p = VehicleParameters(name="t", mass_kg=290.0, rotating_mass_kg=12.0, road_load_a_n=57.0,
                          road_load_b_n_per_mps=0.0, road_load_c_n_per_mps2=0.9,
                          drive_efficiency=0.85, regen_efficiency=0.85)
    model = LongitudinalModel(p, 8.0)
    t, v, pw = [], [], []
    time_s = 0.0
    for _ in range(laps):
        for _ in range(60):            # 6 s on 30 kW
            t.append(time_s)
            v.append(model.speed_mps)
            pw.append(30e3)
            model.step(0.1, 30e3)
            time_s += 0.1
        while model.speed_mps > 8.0:   # brake at 5 m/s² to 8 m/s
            t.append(time_s)
            v.append(model.speed_mps)
            pw.append(0.0)
            model.step(0.1, 0.0, brake_force_n=5.0 * p.equivalent_mass_kg)
            time_s += 0.1
    n = len(t)
    power = np.asarray(pw)
    rec = EnduranceRecord(
        source="lap", kind="replay", time_s=np.asarray(t), speed_mps=np.asarray(v),
        pack_current_a=power / V_PACK, pack_voltage_v=np.full(n, V_PACK),
        motor_rms_a=np.vstack([power / 300.0] * 2), coolant_c=np.full((2, n), T_COOL),
        cell_temp_c=np.full(n, 25.0), soc_pct=np.full(n, 90.0), motor_temp_c=np.full(n, T_COOL),
        in_race=np.ones(n, dtype=bool), motor_names=("RL", "RR"))
    return rec, p


def test_full_model_trace_reproduces_record_and_gains_less_than_rule() -> None:
    rec, p = lap_record()
    t_rec = float(np.sum(rec.dt_s))
    unit = scaled_trace(rec, p, 1.0)
    assert unit.race_time_s == pytest.approx(t_rec, rel=0.01)
    assert np.max(np.abs(unit.speed_mps - rec.speed_mps)) < 0.5
    faster = scaled_trace(rec, p, 1.3)
    assert faster.race_time_s < unit.race_time_s
    # corners are not power-limited: less than the P ∝ v³ rule's gain
    gain = 1.0 - faster.race_time_s / unit.race_time_s
    rule = first_order_margin(10.0, 50.0, t_rec, 0.3).speed_gain_fraction
    assert 0.0 < gain < rule
    # braking points hold: the scaled car still slows to the corner speed
    assert faster.speed_mps.min() == pytest.approx(rec.speed_mps.min(), abs=0.5)


def test_study_on_synthetic_lap() -> None:
    rec, p = lap_record(laps=20)
    study = run_study(rec, flat_pack(), one_node(), LIMITS, p)
    assert study.first_order.binding in ("SoC_min", "T_max")
    assert study.full_model.power_scale > 1.0
    assert study.full_model.endurance_time_s < study.record.endurance_time_s


def write_sim_dir(d: Path, n: int = 400) -> None:
    cols = ["t_s", "lap", "speed_mps", "i_rms_rl_a", "i_rms_rr_a", "pack_current_a",
            "pack_voltage_v", "soc_pct", "cell_temp_max_c", "winding_rl_c", "winding_rr_c",
            "coolant_c", "reason"]
    with (d / "signals.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for k in range(n):
            w.writerow([0.1 * (k + 1), 0 if k < 100 else 1, 10.0, 50, 50, 20, 550, 90, 30,
                        50, 50, 35, "NONE"])
    (d / "summary.json").write_text(json.dumps({"check_lap_times_s": [10.0],
                                                "lap_times_s": [30.0]}))


def test_load_sim_dir_race_window(tmp_path: Path) -> None:
    write_sim_dir(tmp_path)
    rec = load_record(tmp_path, ("RL", "RR"))
    assert rec.kind == "sim" and rec.n == 400
    assert int(rec.in_race.sum()) == 300   # lap 0 is the check lap


def test_cli_on_sim_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_sim_dir(tmp_path)
    out = tmp_path / "m.json"
    rc = powerctl(["margin", "--config", str(CONFIG), "--log", str(tmp_path),
                   "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert data["first_order"]["power_scale"] > 1.0
    assert "Average battery power (kW)" in capsys.readouterr().out


@pytest.mark.parametrize("case", ["missing", "no_signals", "bad_column", "not_csv", "config"])
def test_cli_bad_input_one_line(case: str, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "x"
    config = str(CONFIG)
    if case == "no_signals":
        log.mkdir()
    elif case == "bad_column":
        log = tmp_path / "s.csv"
        log.write_text("time_s,pack_current_a\n" + "".join(f"{k},1\n" for k in range(20)))
    elif case == "not_csv":
        log = tmp_path / "run.log"
        log.write_text("(0.0) can0 123#00\n")
    elif case == "config":
        write_sim_dir(tmp_path)
        log = tmp_path
        config = str(tmp_path / "nope.toml")
    rc = powerctl(["margin", "--config", config, "--log", str(log)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    expected = {"missing": "not found", "no_signals": "signals.csv",
                "bad_column": "missing column", "not_csv": "replay", "config": "--config"}
    assert expected[case] in err


def test_load_replay_table_converts_peak_to_rms(tmp_path: Path) -> None:
    cols = ["time_s", "soc_pct", "hottest_node_c_rl", "hottest_node_c_rr", "pack_current_a",
            "pack_voltage_v", "phase_current_peak_a_rl", "phase_current_peak_a_rr",
            "coolant_temp_c_rl", "coolant_temp_c_rr", "vehicle_speed_mps", "discharge_reason"]
    path = tmp_path / "signals.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for k in range(1000):   # 100 Hz → block-averaged to 10 Hz
            w.writerow([0.01 * k, 90, 40, 41, 20, 550, -100, 100, 35, 35, 12.0, "NONE"])
    rec = load_record(path, ("RL", "RR"), rms_per_peak=0.7)
    assert rec.kind == "replay" and rec.n == 100
    assert np.allclose(rec.motor_rms_a, 70.0)
    assert rec.motor_temp_c.max() == pytest.approx(41.0)
