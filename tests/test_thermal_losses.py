"""Losses beyond copper in the runtime LPTN: iron loss, AC copper factor, ambient exchange."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.thermal.horizon import HorizonTable, exact_coefficients
from controller.thermal.losses import build_motor_network
from controller.thermal.model import MotorThermalModel, MotorThermalPair
from controller.thermal.params import (
    LossParameters,
    MotorThermalParameters,
    load_motor_thermal_parameters,
)
from controller.thermal.predictor import (
    ThermalState,
    max_constant_current_a,
    predictor_for,
    temps_at_horizon,
)
from controller.thermal.tooth import build_tooth_network

ROOT = Path(__file__).resolve().parents[1]
MOTOR = ROOT / "config" / "motors" / "emrax188hv.toml"
DT = 0.01
#: Whole-motor coefficients like the reference motor's (sim_harness/thermal/reference.py).
K_H, K_E, K_AC = 0.08, 1e-4, 2e-7
G_AMB, T_AMB = 2.0, 20.0


@pytest.fixture(scope="module")
def base() -> MotorThermalParameters:
    return load_motor_thermal_parameters(MOTOR)


def _with(base: MotorThermalParameters, **kw: float | str) -> MotorThermalParameters:
    return replace(base, losses=replace(LossParameters(pole_pairs=10), **kw))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def lossy(base: MotorThermalParameters) -> MotorThermalParameters:
    return _with(base, k_h_w_per_hz=K_H, k_e_w_per_hz2=K_E, k_ac_per_hz2=K_AC)


# --- defaults and the 2-argument call ---------------------------------------------------------


def test_shipped_file_is_copper_only(base: MotorThermalParameters) -> None:
    assert base.losses.pole_pairs == 10
    assert base.losses.k_h_w_per_hz == base.losses.k_e_w_per_hz2 == base.losses.k_ac_per_hz2 == 0
    model = MotorThermalModel(base, DT, 25.0)
    assert model.copper_only
    assert model.network == build_tooth_network(base)  # nothing attached


def test_zero_coefficients_reproduce_the_old_model_exactly(base: MotorThermalParameters) -> None:
    old = MotorThermalModel(base, DT, 25.0)
    # iron loss configured but the motor at standstill (extended code path, zero sources)
    iron = MotorThermalModel(_with(base, k_h_w_per_hz=K_H, k_e_w_per_hz2=K_E), DT, 25.0)
    ac = MotorThermalModel(_with(base, k_ac_per_hz2=K_AC), DT, 25.0)
    assert not iron.copper_only and not ac.copper_only
    for k in range(3000):
        i = 50.0 + 90.0 * ((k // 400) % 2)
        old.step(i, 30.0)
        iron.step(i, 30.0, 0.0)
        ac.step(i, 30.0)  # the 2-argument call: speed 0
    assert iron.temps_c == old.temps_c
    assert ac.temps_c == old.temps_c


def test_speed_is_ignored_by_a_copper_only_model(base: MotorThermalParameters) -> None:
    a = MotorThermalModel(base, DT, 25.0)
    b = MotorThermalModel(base, DT, 25.0)
    for _ in range(500):
        a.step(120.0, 30.0)
        b.step(120.0, 30.0, 7000.0, 40.0)
    assert a.temps_c == b.temps_c


# --- the new terms against hand-computed numbers ------------------------------------------------


def test_loss_terms_by_hand(lossy: MotorThermalParameters) -> None:
    model = MotorThermalModel(lossy, DT, 25.0)
    f = 10 * 5000.0 / 60.0  # 833.33 Hz
    p_fe = 0.08 * f + 1e-4 * f * f  # 66.667 + 69.444 W
    assert model.iron_loss_w(5000.0) == pytest.approx(136.1111, rel=1e-6)
    assert model.iron_loss_w(-5000.0) == pytest.approx(p_fe, rel=1e-12)
    # copper at 25 °C: 3 I² R_phase [1 + α (25 - 20)] × (1 + k_ac f²)
    r = 0.015 * (1.0 + 0.00393 * 5.0)
    assert model.copper_loss_w(100.0, 5000.0) == pytest.approx(
        3.0 * 100.0**2 * r * (1.0 + 2e-7 * f * f), rel=1e-9
    )
    share = model.network.losses.iron_share
    names = model.network.node_names
    assert sum(share) == pytest.approx(1.0)
    assert all((s > 0.0) == n.startswith("iron") for s, n in zip(share, names, strict=True))
    caps = model.network.capacitance_j_k
    io, ii = names.index("iron_outer"), names.index("iron_inner")
    assert share[io] / share[ii] == pytest.approx(caps[io] / caps[ii])


@pytest.mark.parametrize(("current", "speed"), [(0.0, 6000.0), (100.0, 5000.0), (180.0, 8000.0)])
def test_energy_balance_with_iron_loss_closes(
    lossy: MotorThermalParameters, current: float, speed: float
) -> None:
    """Heat in (copper I² (1 + k_ac f²) R(T) at each step start + iron) = to coolant + stored."""
    dt = 0.1
    model = MotorThermalModel(lossy, dt, 25.0)
    net = model.network
    hub = net.index("hub")
    g_hub = net.boundary_links[0].conductance_w_k
    caps = np.asarray(net.capacitance_j_k)
    a, b = net.copper_coefficients()
    f = 10 * speed / 60.0
    p_fe_net = (K_H * f + K_E * f * f) / 36.0
    x0 = np.asarray(model.temps_c)
    e_in = e_out = 0.0
    coolant = 30.0
    for _ in range(round(600.0 / dt)):
        x = np.asarray(model.temps_c)
        e_in += dt * (float(np.sum(current**2 * (1 + K_AC * f * f) * (a + b * x))) + p_fe_net)
        model.step(current, coolant, speed)
        x_new = np.asarray(model.temps_c)
        e_out += dt * g_hub * 0.5 * ((x[hub] - coolant) + (x_new[hub] - coolant))
    stored = float(caps @ (np.asarray(model.temps_c) - x0))
    assert e_in > 0.0
    assert abs(e_in - e_out - stored) / e_in < 1e-3


def test_long_run_equals_the_analytic_steady_state(lossy: MotorThermalParameters) -> None:
    model = MotorThermalModel(lossy, 1.0, 30.0)
    for _ in range(20000):
        model.step(90.0, 30.0, 6000.0)
    net = model.network
    ac = net.losses.ac_factor(6000.0)
    q_fe = np.asarray(net.losses.iron_share) * net.losses.iron_loss_w(6000.0)
    ref = net.steady_state_c(90.0 * math.sqrt(ac), (30.0,), q_fe)
    np.testing.assert_allclose(model.temps_c, ref, atol=1e-6)
    # the iron loss heats the motor: hotter than copper only
    assert max(ref) > max(net.steady_state_c(90.0 * math.sqrt(ac), (30.0,))) + 1.0


def test_ambient_exchange_is_a_second_boundary(base: MotorThermalParameters) -> None:
    params = _with(base, ambient_conductance_w_k=G_AMB, ambient_temp_c=T_AMB)
    net = build_motor_network(params)
    assert net.boundary_names == ("coolant", "ambient")
    link = net.boundary_links[1]
    assert net.node_names[link.node] == "winding_outer"
    assert link.conductance_w_k == pytest.approx(G_AMB / 36.0)
    model = MotorThermalModel(params, 1.0, 30.0)
    hot = MotorThermalModel(params, 1.0, 30.0)
    for _ in range(20000):
        model.step(80.0, 30.0)  # ambient None: the file's 20 °C
        hot.step(80.0, 30.0, 0.0, 60.0)
    np.testing.assert_allclose(model.temps_c, net.steady_state_c(80.0, (30.0, T_AMB)), atol=1e-6)
    np.testing.assert_allclose(hot.temps_c, net.steady_state_c(80.0, (30.0, 60.0)), atol=1e-6)
    assert hot.hottest_temp_c > model.hottest_temp_c


# --- input guards -------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e7])
def test_bad_speed_holds_the_last_valid_speed(lossy: MotorThermalParameters, bad: float) -> None:
    a = MotorThermalModel(lossy, DT, 25.0)
    b = MotorThermalModel(lossy, DT, 25.0)
    for _ in range(100):
        a.step(100.0, 30.0, 4000.0)
        b.step(100.0, 30.0, 4000.0)
    for _ in range(100):
        a.step(100.0, 30.0, bad)
        b.step(100.0, 30.0, 4000.0)
    assert a.temps_c == b.temps_c
    assert all(math.isfinite(t) for t in a.temps_c)


def test_bad_ambient_holds_the_last_valid_ambient(base: MotorThermalParameters) -> None:
    params = _with(base, ambient_conductance_w_k=G_AMB, ambient_temp_c=T_AMB)
    a = MotorThermalModel(params, DT, 25.0)
    b = MotorThermalModel(params, DT, 25.0)
    for k in range(200):
        a.step(100.0, 30.0, 0.0, 35.0 if k < 100 else math.nan)
        b.step(100.0, 30.0, 0.0, 35.0)
    assert a.temps_c == b.temps_c


def test_pair_steps_lossy_models_with_their_speeds(lossy: MotorThermalParameters) -> None:
    a, b = MotorThermalModel(lossy, DT, 25.0), MotorThermalModel(lossy, DT, 25.0)
    ra, rb = MotorThermalModel(lossy, DT, 25.0), MotorThermalModel(lossy, DT, 25.0)
    pair = MotorThermalPair(a, b)
    assert not pair.fused
    for _ in range(300):
        pair.step(100.0, 30.0, 90.0, 31.0, 5000.0, 5100.0)
        ra.step(100.0, 30.0, 5000.0)
        rb.step(90.0, 31.0, 5100.0)
    assert a.temps_c == ra.temps_c and b.temps_c == rb.temps_c


# --- predictor ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def warm_lossy(lossy: MotorThermalParameters) -> MotorThermalModel:
    model = MotorThermalModel(lossy, DT, 30.0)
    for k in range(12000):
        model.step(60.0 + 40.0 * ((k // 700) % 2), 32.0, 3000.0 + 2000.0 * ((k // 500) % 3))
    return model


def _hold(model: MotorThermalModel, current: float, coolant: float, speed: float,
          horizon: float) -> MotorThermalModel:
    copy = MotorThermalModel(model.network, model.dt_s, 0.0)
    copy.set_temps(model.temps_c)
    for _ in range(round(horizon / model.dt_s)):
        copy.step(current, coolant, speed)
    return copy


@pytest.mark.parametrize("speed", [0.0, 3000.0, 6000.0, 8000.0])
@pytest.mark.parametrize(("horizon", "coolant"), [(2.0, 35.0), (30.0, 40.0), (120.0, 30.0)])
def test_limit_held_at_speed_ends_within_half_a_kelvin_of_t_max(
    warm_lossy: MotorThermalModel, speed: float, horizon: float, coolant: float
) -> None:
    t_max = 100.0
    i_max = max_constant_current_a(warm_lossy, coolant, horizon, t_max, speed_rpm=speed)
    assert 0.0 < i_max < 2000.0
    end = _hold(warm_lossy, i_max, coolant, speed, horizon)
    assert abs(end.hottest_temp_c - t_max) < 0.5
    assert _hold(warm_lossy, 1.05 * i_max, coolant, speed, horizon).hottest_temp_c > t_max
    exact = predictor_for(warm_lossy.network).max_constant_current_exact_a(
        warm_lossy.temps_c, coolant, horizon, t_max, speed_rpm=speed
    )
    assert abs(i_max - exact) < 0.05


def test_speed_lowers_the_limit(warm_lossy: MotorThermalModel) -> None:
    limits = [max_constant_current_a(warm_lossy, 35.0, 30.0, 100.0, speed_rpm=n)
              for n in (0.0, 2000.0, 4000.0, 6000.0, 8000.0)]
    assert all(hi > lo for hi, lo in itertools.pairwise(limits))


def test_ac_factor_alone_scales_the_limit_by_its_square_root(base: MotorThermalParameters) -> None:
    """Superposition check: with only k_ac the limit at speed n is I(0) / sqrt(1 + k_ac f²)."""
    model = MotorThermalModel(_with(base, k_ac_per_hz2=K_AC), DT, 30.0)
    for _ in range(6000):
        model.step(90.0, 32.0)
    i0 = max_constant_current_a(model, 35.0, 30.0, 100.0, speed_rpm=0.0)
    i6 = max_constant_current_a(model, 35.0, 30.0, 100.0, speed_rpm=6000.0)
    assert i6 == pytest.approx(i0 / math.sqrt(1.0 + K_AC * 1000.0**2), rel=1e-3)


def test_default_speed_is_the_models_last_speed(warm_lossy: MotorThermalModel) -> None:
    explicit = max_constant_current_a(warm_lossy, 35.0, 30.0, 100.0,
                                      speed_rpm=warm_lossy.last_speed_rpm)
    assert max_constant_current_a(warm_lossy, 35.0, 30.0, 100.0) == explicit
    assert max_constant_current_a(warm_lossy, 35.0, 30.0, 100.0, speed_rpm=math.nan) == explicit
    state = ThermalState(warm_lossy.network, warm_lossy.temps_c)
    assert max_constant_current_a(state, 35.0, 30.0, 100.0, speed_rpm=math.nan) == 0.0
    assert max_constant_current_a(state, 35.0, 30.0, 100.0) == max_constant_current_a(
        state, 35.0, 30.0, 100.0, speed_rpm=0.0
    )


def test_temps_at_horizon_with_speed_matches_stepping(warm_lossy: MotorThermalModel) -> None:
    pred = temps_at_horizon(warm_lossy, 120.0, 35.0, 30.0, speed_rpm=7000.0)
    stepped = _hold(warm_lossy, 120.0, 35.0, 7000.0, 30.0)
    np.testing.assert_allclose([pred[n] for n in warm_lossy.node_names], stepped.temps_c,
                               atol=0.02)


def test_table_iron_and_ambient_columns_interpolate(base: MotorThermalParameters) -> None:
    params = _with(base, k_h_w_per_hz=K_H, k_e_w_per_hz2=K_E, k_ac_per_hz2=K_AC,
                   ambient_conductance_w_k=G_AMB, ambient_temp_c=T_AMB)
    net = build_motor_network(params)
    table = HorizonTable(net, 30.0)
    n = net.n_nodes
    assert table.interpolated_coefficients(0.0).shape[-1] == n + 2 + 1 + 1
    s_grid = np.asarray(table.s_a2)
    for s in 0.5 * (s_grid[:-1] + s_grid[1:]):
        exact = exact_coefficients(net, float(s), table.times_s)
        err = np.abs(table.interpolated_coefficients(float(s)) - exact)
        assert float(err[..., n + 3].max()) * table.iron_max_w <= table.tol_k + 1e-9
    # the limit with both extra boundaries/sources agrees with the exact root find
    state = ThermalState(net, (60.0,) * n)
    pred = predictor_for(net)
    fast = pred.max_constant_current_a(state.temps_c, 35.0, 30.0, 100.0, speed_rpm=6000.0,
                                       ambient_temp_c=40.0)
    exact_i = pred.max_constant_current_exact_a(state.temps_c, 35.0, 30.0, 100.0,
                                                speed_rpm=6000.0, ambient_temp_c=40.0)
    assert fast == pytest.approx(exact_i, abs=0.05)


# --- parameter file -----------------------------------------------------------------------------


def _write(tmp_path: Path, old: str, new: str) -> Path:
    text = MOTOR.read_text(encoding="utf-8")
    assert old in text
    out = tmp_path / "motor.toml"
    out.write_text(text.replace(old, new), encoding="utf-8")
    return out


def test_file_keys_are_read(tmp_path: Path) -> None:
    p = _write(tmp_path, "k_h_w_per_hz = 0.0 ", "k_h_w_per_hz = 0.08 ")
    params = load_motor_thermal_parameters(p)
    assert params.losses.k_h_w_per_hz == 0.08
    assert not MotorThermalModel(params, DT, 25.0).copper_only


def test_speed_losses_need_pole_pairs(tmp_path: Path) -> None:
    text = MOTOR.read_text(encoding="utf-8")
    text = text.replace("pole_pairs = 10 ", "# ").replace("k_e_w_per_hz2 = 0.0 ",
                                                          "k_e_w_per_hz2 = 1e-4 ")
    p = tmp_path / "motor.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"losses\.pole_pairs"):
        load_motor_thermal_parameters(p)


def test_ambient_conductance_needs_a_temperature(tmp_path: Path) -> None:
    text = MOTOR.read_text(encoding="utf-8")
    text = text.replace("conductance_w_k = 0.0 ", "conductance_w_k = 2.0 ").replace(
        "temp_c = 25.0 ", "# ")
    p = tmp_path / "motor.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"ambient\.temp_c"):
        load_motor_thermal_parameters(p)


def test_vehicle_pole_pairs_must_agree(tmp_path: Path) -> None:
    motor = tmp_path / "motors" / "m.toml"
    motor.parent.mkdir()
    motor.write_text(MOTOR.read_text(encoding="utf-8"), encoding="utf-8")
    car = tmp_path / "car.toml"
    car.write_text('[motor]\nthermal_params = "motors/m.toml"\npole_pairs = 10\n', encoding="utf-8")
    assert load_motor_thermal_parameters(car).losses.pole_pairs == 10
    car.write_text('[motor]\nthermal_params = "motors/m.toml"\npole_pairs = 4\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="pole_pairs"):
        load_motor_thermal_parameters(car)


def test_describe_lists_the_loss_coefficients(tmp_path: Path) -> None:
    from sim_harness.thermal.command import format_derivation

    p = _write(tmp_path, "k_e_w_per_hz2 = 0.0 ", "k_e_w_per_hz2 = 0.0001 ")
    text = format_derivation(str(p))
    for name in ("k_h (iron, hysteresis)", "k_e (iron, eddy)", "k_ac (AC copper)",
                 "G_amb (ambient exchange)"):
        assert name in text
    row = next(line for line in text.splitlines() if "k_e (iron, eddy)" in line)
    assert "0.0001" in row and "P_fe = 100 W" in row  # 1e-4 × (1000 Hz)² at 6000 rpm


def test_runtime_model_equals_the_diagnosis_model(base: MotorThermalParameters) -> None:
    """The motor file's losses run by the controller give the sensor temperature the residual
    diagnosis (sim_harness/diagnose/thermal.py) fitted them on, effects in the same places."""
    from sim_harness.diagnose.thermal import STEP_S, MotorSetup, ThermalData, ThermalProblem

    rng = np.random.default_rng(7)
    k = 400
    data = ThermalData(
        "synthetic",
        np.arange(k, dtype=np.float64) * STEP_S,
        rng.uniform(0.0, 150.0, k),
        rng.uniform(-500.0, 8000.0, k),
        np.linspace(25.0, 40.0, k),
        np.full(k, 30.0),
    )
    values = {"convection_scale": 1.0, "capacitance_scale": 1.0, "k_h_w_per_hz": K_H,
              "k_e_w_per_hz2": K_E, "k_ac_per_hz2": K_AC, "ambient_g_w_k": G_AMB,
              "ambient_temp_c": T_AMB}
    problem = ThermalProblem(data, data, MotorSetup(base, 10, "test"))
    ref = problem.simulate(("iron_loss", "ac_copper_loss", "ambient_exchange"), values, data)
    params = _with(base, k_h_w_per_hz=K_H, k_e_w_per_hz2=K_E, k_ac_per_hz2=K_AC,
                   ambient_conductance_w_k=G_AMB, ambient_temp_c=T_AMB)
    model = MotorThermalModel(params, STEP_S, 30.0)
    ours = [model.sensor_temp_c]
    for j in range(k - 1):
        model.step(float(data.i_rms_a[j]), float(data.coolant_c[j]), float(data.speed_rpm[j]))
        ours.append(model.sensor_temp_c)
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_old_format_key_still_loads_with_a_note(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = MOTOR.read_text(encoding="utf-8")
    assert "format_version = 1\n" in text
    p = tmp_path / "old.toml"
    p.write_text(text.replace("format_version = 1\n", 'format = "powerctl.motor_thermal/1"\n'),
                 encoding="utf-8")
    assert load_motor_thermal_parameters(p).n_teeth == load_motor_thermal_parameters(MOTOR).n_teeth
    note = capsys.readouterr().err.strip()
    assert note.count("\n") == 0 and "'format'" in note and "format_version = 1" in note
    p.write_text(text.replace("format_version = 1\n", 'format = "powerctl.motor_thermal/9"\n'),
                 encoding="utf-8")
    with pytest.raises(ConfigError, match=r"old.toml: key 'format' .*expected format_version = 1"):
        load_motor_thermal_parameters(p)
    p.write_text(text.replace("format_version = 1\n", "format_version = 2\n"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"old.toml: key 'format_version' = 2 .*expected 1"):
        load_motor_thermal_parameters(p)


def test_misspelt_table_is_a_one_line_error(tmp_path: Path) -> None:
    p = tmp_path / "typo.toml"
    p.write_text(MOTOR.read_text(encoding="utf-8").replace("[ambient]", "[ambiant]"),
                 encoding="utf-8")
    with pytest.raises(ConfigError, match=r"typo.toml: unknown key 'ambiant' \(expected") as info:
        load_motor_thermal_parameters(p)
    assert "\n" not in str(info.value)
