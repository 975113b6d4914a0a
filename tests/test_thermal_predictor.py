"""Horizon predictor: closed form vs stepping, the constant-current limit, the fast table path."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.thermal.horizon import HorizonTable, exact_coefficients, instants_s
from controller.thermal.lptn import BoundaryLink, Link, ThermalNetwork
from controller.thermal.model import MotorThermalModel, MotorThermalPair
from controller.thermal.params import load_motor_thermal_parameters
from controller.thermal.predictor import (
    ThermalState,
    max_constant_current_a,
    predictor_for,
    prepare_horizons,
    temps_at_horizon,
)

MOTOR = Path(__file__).resolve().parents[1] / "config" / "motors" / "emrax188hv.toml"
DT = 0.01


@pytest.fixture(scope="module")
def warm_model() -> MotorThermalModel:
    model = MotorThermalModel(load_motor_thermal_parameters(MOTOR), DT, 30.0)
    for k in range(15000):  # 150 s of a varying load
        model.step(60.0 + 40.0 * ((k // 700) % 2), 32.0)
    return model


@pytest.fixture(scope="module")
def states(warm_model: MotorThermalModel) -> list[tuple[float, ...]]:
    """Varied states: a random load walk, plus hand-made ones (hot hub, cold winding, ...)."""
    rng = np.random.default_rng(3)
    model = MotorThermalModel(warm_model.network, 0.5, 25.0)
    out: list[tuple[float, ...]] = []
    for _ in range(40):
        for _ in range(int(rng.integers(5, 60))):
            model.step(float(rng.uniform(0.0, 150.0)), 30.0)
        out.append(model.temps_c)
    n = warm_model.network.n_nodes
    hub = warm_model.network.index("hub")
    hot_hub = [40.0] * n
    hot_hub[hub] = 90.0  # slow node hot, fast nodes cool
    out += [tuple(hot_hub), (25.0,) * n, (-20.0,) * n, (95.0,) * n]
    return out


def _hold(
    model: MotorThermalModel, current: float, coolant: float, horizon: float
) -> MotorThermalModel:
    copy = MotorThermalModel(model.network, model.dt_s, 0.0)
    copy.set_temps(model.temps_c)
    for _ in range(round(horizon / model.dt_s)):
        copy.step(current, coolant)
    return copy


def test_closed_form_matches_stepping(warm_model: MotorThermalModel) -> None:
    pred = temps_at_horizon(warm_model, 140.0, 35.0, 30.0)
    stepped = _hold(warm_model, 140.0, 35.0, 30.0)
    np.testing.assert_allclose([pred[n] for n in warm_model.node_names], stepped.temps_c, atol=0.02)


@pytest.mark.parametrize("current", [0.0, 80.0, 200.0, 400.0])
@pytest.mark.parametrize("horizon", [0.5, 30.0, 1e4])
def test_fast_temps_at_horizon_equals_modal_trajectory(
    warm_model: MotorThermalModel, current: float, horizon: float
) -> None:
    pred = predictor_for(warm_model.network)
    fast = pred.temps_at_horizon_c(warm_model.temps_c, current, 33.0, horizon)
    ref = pred.trajectory_c(warm_model.temps_c, current, 33.0, (horizon,))[0]
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    ("horizon", "coolant"), [(2.0, 35.0), (10.0, 25.0), (20.0, 40.0), (120.0, 30.0), (300.0, 45.0)]
)
def test_max_current_holds_hottest_node_at_t_max(
    warm_model: MotorThermalModel, horizon: float, coolant: float
) -> None:
    t_max = 100.0
    i_max = max_constant_current_a(warm_model, coolant, horizon, t_max)
    assert 0.0 < i_max < 2000.0
    end = _hold(warm_model, i_max, coolant, horizon)
    assert abs(end.hottest_temp_c - t_max) < 0.5
    hotter = _hold(warm_model, 1.05 * i_max, coolant, horizon)
    assert hotter.hottest_temp_c > t_max


@pytest.mark.parametrize("horizon", [2.0, 10.0, 30.0, 120.0])
def test_fast_limit_equals_exact_root_find(
    warm_model: MotorThermalModel, states: list[tuple[float, ...]], horizon: float
) -> None:
    """The table path agrees with the eigendecomposition-per-evaluation root find, and holding
    its answer keeps the exact peak within the table tolerance of T_max."""
    pred = predictor_for(warm_model.network)
    table = pred.table(horizon)
    checked = 0
    for k, x in enumerate(states):
        coolant = 25.0 + 20.0 * (k % 5) / 4.0
        fast = pred.max_constant_current_a(x, coolant, horizon, 100.0)
        exact = pred.max_constant_current_exact_a(x, coolant, horizon, 100.0)
        if exact == 0.0:
            assert fast == 0.0
            continue
        checked += 1
        peak = pred.peak_over_horizon_c(x, fast, coolant, horizon)
        assert peak <= 100.0 + table.tol_k + 1e-3
        assert peak >= 100.0 - 0.05
        assert fast == pytest.approx(exact, rel=2e-3)
    assert checked >= 30


@pytest.mark.parametrize("horizon", [60.0, 600.0, 3000.0])
def test_peak_inside_the_horizon_binds(horizon: float) -> None:
    """A small heated node on a hot, slowly cooling body: the hottest instant is not the end."""
    net = ThermalNetwork(
        node_names=("w", "body"),
        capacitance_j_k=(5.0, 500.0),
        links=(Link(0, 1, 2.0),),
        boundary_names=("coolant",),
        boundary_links=(BoundaryLink(1, 0, 1.0),),
        loss_share=(1.0, 0.0),
        resistance_ref_ohm=1e-3,
        resistance_ref_temp_c=20.0,
        alpha_per_k=0.00393,
        sensor_node="w",
    )
    pred = predictor_for(net)
    x = (90.0, 95.0)
    fast = pred.max_constant_current_a(x, 25.0, horizon, 100.0)
    exact = pred.max_constant_current_exact_a(x, 25.0, horizon, 100.0)
    assert fast == pytest.approx(exact, rel=1e-4)
    peaks = pred.trajectory_c(x, fast, 25.0, instants_s(horizon)).max(axis=1)
    assert int(peaks.argmax()) < peaks.size - 1  # binding instant inside the horizon
    assert 100.0 - 0.01 < peaks.max() <= 100.0 + 0.021
    assert peaks[-1] < 99.0


def test_table_interpolation_within_tolerance(warm_model: MotorThermalModel) -> None:
    table = HorizonTable(warm_model.network, 30.0)
    scale = np.full(table.n + 2, 400.0)
    scale[-1] = 1.0
    rng = np.random.default_rng(5)
    for s in rng.uniform(0.0, table.s_a2[-1], 40):
        exact = exact_coefficients(warm_model.network, float(s), table.times_s)
        err = np.abs(table.interpolated_coefficients(float(s)) - exact) @ scale
        assert float(err.max()) <= 1.5 * table.tol_k
    assert 4 <= table.n_points <= 400
    with pytest.raises(ConfigError, match="outside the table"):
        table.interpolated_coefficients(2.0 * table.s_a2[-1] + 1.0)


def test_out_of_envelope_uses_the_exact_path(warm_model: MotorThermalModel) -> None:
    pred = predictor_for(warm_model.network)
    x = warm_model.temps_c
    table = pred.table(30.0)
    assert not table.covers(x, 35.0, 450.0)
    high = pred.max_constant_current_a(x, 35.0, 30.0, 450.0)
    assert high == pytest.approx(pred.max_constant_current_exact_a(x, 35.0, 30.0, 450.0))
    # a short horizon at a small upper bound: the table reaches i_upper and may answer with it
    assert pred.max_constant_current_a(x, 35.0, 0.5, 100.0, i_upper_a=50.0) == 50.0


def test_limit_is_zero_when_already_too_hot(warm_model: MotorThermalModel) -> None:
    assert warm_model.hottest_temp_c > 40.0
    assert max_constant_current_a(warm_model, 32.0, 10.0, 40.0) == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_limit_is_zero_for_non_finite_inputs(warm_model: MotorThermalModel, bad: float) -> None:
    assert max_constant_current_a(warm_model, bad, 30.0, 100.0) == 0.0
    state = ThermalState(warm_model.network, (bad, *warm_model.temps_c[1:]))
    assert max_constant_current_a(state, 30.0, 30.0, 100.0) == 0.0
    assert max_constant_current_a(warm_model, 30.0, 30.0, bad) == 0.0


def test_limit_shrinks_with_horizon_and_coolant(warm_model: MotorThermalModel) -> None:
    limits = [max_constant_current_a(warm_model, 35.0, h, 100.0) for h in (5.0, 30.0, 300.0)]
    assert limits[0] > limits[1] > limits[2]
    assert max_constant_current_a(warm_model, 45.0, 30.0, 100.0) < limits[1]


def test_thermal_state_without_model(warm_model: MotorThermalModel) -> None:
    state = ThermalState(warm_model.network, warm_model.temps_c)
    assert temps_at_horizon(state, 0.0, 32.0, 1e6)["hub"] == pytest.approx(32.0, abs=1e-6)
    long = predictor_for(warm_model.network).max_constant_current_a(
        warm_model.temps_c, 25.0, 1e6, 100.0
    )
    ss = warm_model.network.steady_state_c(long, [25.0])
    assert ss.max() == pytest.approx(100.0, abs=0.05)


def test_guess_gives_the_same_limit(warm_model: MotorThermalModel) -> None:
    pred = predictor_for(warm_model.network)
    plain = pred.max_constant_current_exact_a(warm_model.temps_c, 35.0, 30.0, 100.0)
    for guess in (0.5 * plain, plain, 3.0 * plain):
        hinted = pred.max_constant_current_exact_a(
            warm_model.temps_c, 35.0, 30.0, 100.0, i_guess_a=guess
        )
        assert hinted == pytest.approx(plain, abs=0.05)
    assert max_constant_current_a(warm_model, 35.0, 30.0, 100.0, i_guess_a=plain) == pytest.approx(
        plain, abs=0.05
    )


def test_prepare_horizons_builds_the_tables(warm_model: MotorThermalModel) -> None:
    prepare_horizons(warm_model, (7.0, 11.0))
    pred = predictor_for(warm_model.network)
    assert pred.table(7.0) is pred.table(7.0)
    with pytest.raises(ConfigError, match="horizon"):
        pred.table(-1.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300])
def test_non_finite_inputs_never_poison_the_state(
    warm_model: MotorThermalModel, bad: float
) -> None:
    guarded = MotorThermalModel(warm_model.network, DT, 30.0)
    clean = MotorThermalModel(warm_model.network, DT, 30.0)
    for k in range(300):
        current, coolant = 120.0, 31.0
        if k % 7 == 3:
            guarded.step(bad, coolant)  # the last valid current (120 A) is held
        elif k % 7 == 5:
            guarded.step(current, bad)  # the last valid coolant temperature is held
        else:
            guarded.step(current, coolant)
        clean.step(current, coolant)
    assert all(math.isfinite(t) for t in guarded.temps_c)
    np.testing.assert_allclose(guarded.temps_c, clean.temps_c, rtol=1e-12)
    a = MotorThermalModel(warm_model.network, DT, 30.0)
    b = MotorThermalModel(warm_model.network, DT, 30.0)
    pair = MotorThermalPair(a, b)
    pair.step(100.0, 30.0, 100.0, 30.0)
    pair.step(bad, 30.0, 100.0, bad)
    assert all(math.isfinite(t) for t in (*a.temps_c, *b.temps_c))
    assert a.temps_c == b.temps_c
    a.reset(bad)
    assert all(math.isfinite(t) for t in a.temps_c)
    with pytest.raises(ConfigError, match="finite"):
        a.set_temps([bad] * a.network.n_nodes)


def test_bench_functions_report_both_paths() -> None:
    from sim_harness.bench.thermal_models import bench_predictor, bench_thermal_step

    result = bench_thermal_step(20, batch=5)
    assert result["nodes_per_motor"] == 7.0
    assert result["pair_median_us"] > 0.0 and result["two_models_median_us"] > 0.0
    pred = bench_predictor(40, n_states=20)
    assert pred["max_current_median_us"] > 0.0 and pred["temps_at_horizon_median_us"] > 0.0
    assert pred["worst_fast_vs_exact_a"] < 0.5
    assert pred["worst_peak_above_t_max_k"] < 0.05
