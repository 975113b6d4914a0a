"""Thermal network: derivation, steady state, heat-path order, energy balance, discretisation."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.errors import ConfigError
from controller.thermal.lptn import BoundaryLink, Link, ThermalNetwork, discretise
from controller.thermal.model import MotorThermalModel, MotorThermalPair
from controller.thermal.params import (
    Calibration,
    MotorThermalParameters,
    load_motor_thermal_parameters,
)
from controller.thermal.tooth import derive_tooth_network, tooth_copies
from sim_harness.thermal.check import farthest_winding_node, run_check

REPO = Path(__file__).resolve().parents[1]
MOTOR = REPO / "config" / "motors" / "emrax188hv.toml"


@pytest.fixture(scope="module")
def params() -> MotorThermalParameters:
    return load_motor_thermal_parameters(MOTOR)


def test_derived_values_follow_the_formulas(params: MotorThermalParameters) -> None:
    """Spot-check a few derived numbers by hand from the tables of Quilici et al. (2026)."""
    d = derive_tooth_network(params)
    rows = {r.name: r.value for r in d.rows}
    assert rows["k_eq"] == pytest.approx((385 * 3 + 0.25 * 0.5) / 3.5)
    # convection: 1/(h A), A = π d (2π/18) r_pipe, r_pipe = 55 - 5 - 6 mm, halved tooth → ×2
    a_pipe = math.pi * 0.012 * (2 * math.pi / 18) * 0.044
    r_cond = math.log(math.sqrt(0.055 * 0.050) / 0.050) / ((2 * math.pi / 18) * 167 * 0.030)
    assert rows["R[hub–coolant]"] == pytest.approx(2 * (1 / (1000 * a_pipe) + r_cond))
    # copper capacity of one section: ½ · ρ · (2 t_w L_ax Δr) · cp
    v_cu = 2 * 0.003 * 0.045 * (0.035 / params.winding_sections)
    assert rows["C[winding_outer]"] == pytest.approx(0.5 * 8933 * v_cu * 392)
    # copper resistance carried: ½ · 3 · R_phase / 18 → whole motor = copies × that = 3 R_phase
    assert rows["R_cu,network"] * tooth_copies(params) == pytest.approx(3 * 0.015)


def test_calibration_multipliers_scale_the_right_quantities(params: MotorThermalParameters) -> None:
    base = {r.name: r.value for r in derive_tooth_network(params).rows}
    scaled = derive_tooth_network(params.with_calibration(Calibration(2.0, 0.0, 3.0)))
    rows = {r.name: r.value for r in scaled.rows}
    assert rows["C[hub]"] == pytest.approx(3.0 * base["C[hub]"])
    assert rows["R[hub–coolant]"] < base["R[hub–coolant]"]
    assert rows["R[iron_inner–hub]"] == pytest.approx(base["R[iron_inner–hub]"])
    # contact_scale ADDS contact_scale × contact_typical of interface resistance (half tooth: ×2)
    extra = derive_tooth_network(params.with_calibration(Calibration(1.0, 1.5, 1.0)))
    rows = {r.name: r.value for r in extra.rows}
    a_root = (2 * math.pi / 18 * 0.055 - 0.006 - 2 * 0.0035) * 0.030
    added = 2 * 1.5 * params.contact_typical_m2k_w / a_root
    assert rows["R[iron_inner–hub]"] == pytest.approx(base["R[iron_inner–hub]"] + added)


def test_default_network_adds_nothing_beyond_the_paper(params: MotorThermalParameters) -> None:
    """The literal reading of Quilici et al. (2026): eq. 13 k_eq through the winding/insulation, no
    contact resistance."""
    assert params.layer_conduction == "k_eq"
    assert params.contact_total_m2k_w == 0.0
    rows = {r.name: r.value for r in derive_tooth_network(params).rows}
    k_eq = (385 * 0.003 + 0.25 * 0.0005) / 0.0035
    a_flanks = 2 * 0.0175 * 0.045
    assert rows["R[winding_outer–insulation_outer]"] == pytest.approx(
        2 * 0.5 * 0.0035 / (k_eq * a_flanks)
    )
    w_outer = 2 * math.pi / 18 * (0.090 - 0.00875) - 0.013
    assert rows["R[insulation_outer–iron_outer]"] == pytest.approx(
        2 * (0.5 * 0.0005 / (k_eq * a_flanks) + 0.5 * w_outer / (80 * a_flanks))
    )
    # the convection share of the whole-motor resistance: 1/(h · 18 · π d θ r_pipe)
    r_conv_motor = 1 / (1000 * 18 * math.pi * 0.012 * (2 * math.pi / 18) * 0.044)
    net = derive_tooth_network(params).network
    r_motor = net.loss_resistance_k_w() / tooth_copies(params)
    assert r_conv_motor < r_motor < 1.2 * r_conv_motor  # conduction adds < 20 % to convection
    # the old (series layers + epoxy contact) reading stays available and is more resistive
    old = replace(params, layer_conduction="series", contact_resistance_m2k_w=0.9e-4)
    old_net = derive_tooth_network(old).network
    assert old_net.loss_resistance_k_w() / tooth_copies(old) == pytest.approx(0.1763, abs=5e-4)
    assert r_motor == pytest.approx(0.1074, abs=5e-4)


def test_default_network_has_a_steady_state_at_the_peak_current(
    params: MotorThermalParameters,
) -> None:
    """Quilici et al. (2026), Fig. 6b runs 200 A / 25 °C: the literal reading has a (very hot)
    steady state."""
    net = derive_tooth_network(params).network
    ss = net.steady_state_c(200.0, [25.0])
    assert net.node_names[int(np.argmax(ss))] == "winding_outer"
    assert ss.max() > 300.0  # 200 A is a peak rating, not sustainable: well above T_max
    ss100 = net.steady_state_c(100.0, [25.0])
    assert 60.0 < ss100.max() < 100.0  # nominal 100 A continuous stays below T_max = 100 °C


def test_steady_state_equals_analytic_solution(params: MotorThermalParameters) -> None:
    """Long simulation → exact conductance-network solution (L - I²diag(b)) T = I² a + G_b T_c."""
    net = derive_tooth_network(params).network
    ss = net.steady_state_c(80.0, [30.0])
    # independent: solve the node balance Σ G (T_j - T_i) + Q_i(T_i) = 0 by fixed-point iteration
    lap = net.laplacian_w_k()
    gb = net.boundary_matrix_w_k()[:, 0]
    a, b = net.copper_coefficients()
    t = np.full(net.n_nodes, 30.0)
    for _ in range(200):
        t = np.linalg.solve(lap, 80.0**2 * (a + b * t) + gb * 30.0)
    np.testing.assert_allclose(ss, t, atol=1e-9)
    model = MotorThermalModel(net, 5.0, 30.0)
    for _ in range(4000):  # 20000 s ≫ slowest time constant
        model.step(80.0, 30.0)
    np.testing.assert_allclose(model.temps_c, ss, atol=1e-6)


def test_farthest_winding_section_is_hottest_and_order_follows_heat_path(
    params: MotorThermalParameters,
) -> None:
    for sections in (2, 3):
        net = derive_tooth_network(replace(params, winding_sections=sections)).network
        far = farthest_winding_node(net)
        assert far == "winding_outer"
        for current in (50.0, 120.0):
            ss = net.steady_state_c(current, [25.0])
            assert net.node_names[int(np.argmax(ss))] == far
            # every link carries heat from the earlier node on the heat path to the later one
            order = {name: k for k, name in enumerate(net.heat_path)}
            for link in net.links:
                hot, cold = sorted((link.a, link.b), key=lambda i: order[net.node_names[i]])
                assert ss[hot] > ss[cold], link.name
            assert ss[net.index("hub")] > 25.0


@pytest.mark.parametrize("current", [100.0, 200.0])
def test_energy_balance_closes(params: MotorThermalParameters, current: float) -> None:
    model = MotorThermalModel(params, 0.1, 25.0)
    res = run_check(model, current, 25.0, 1800.0, 100.0)
    assert res.energy_balance_error < 1e-3
    assert res.hottest == res.farthest_winding_node == "winding_outer"


def test_check_reports_runaway_honestly(params: MotorThermalParameters) -> None:
    model = MotorThermalModel(params, 0.5, 25.0)
    low = run_check(model, 100.0, 25.0, 600.0, 100.0)
    assert low.steady_state_c is not None and low.time_to_95pct_s is not None
    assert low.runaway_current_a > 100.0
    with pytest.raises(ConfigError, match="runaway"):
        model.network.steady_state_c(1.01 * low.runaway_current_a, [25.0])
    model.network.steady_state_c(0.99 * low.runaway_current_a, [25.0])


def _chain(n: int, caps: list[float], gs: list[float], g_cool: float) -> ThermalNetwork:
    return ThermalNetwork(
        node_names=tuple(f"n{i}" for i in range(n)),
        capacitance_j_k=tuple(caps),
        links=tuple(Link(i, i + 1, gs[i]) for i in range(n - 1)),
        boundary_names=("coolant",),
        boundary_links=(BoundaryLink(n - 1, 0, g_cool),),
        loss_share=(1.0,) + (0.0,) * (n - 1),
        resistance_ref_ohm=1e-3,
        resistance_ref_temp_c=20.0,
        alpha_per_k=0.0,
        sensor_node="n0",
    )


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(2, 6),
    dt=st.floats(1e-4, 1e6),
    log_caps=st.lists(st.floats(-2.0, 4.0), min_size=6, max_size=6),
    log_gs=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
)
def test_exact_discretisation_stable_for_any_step(
    n: int, dt: float, log_caps: list[float], log_gs: list[float]
) -> None:
    net = _chain(
        n, [10.0**c for c in log_caps[:n]], [10.0**g for g in log_gs[: n - 1]], 10.0 ** log_gs[-1]
    )
    d = discretise(net, dt)
    assert np.max(np.abs(np.linalg.eigvals(d.ad))) <= 1.0 + 1e-12
    assert np.all(d.ad >= -1e-12)  # exp of a Metzler matrix is non-negative
    # uniform coolant temperature is a fixed point; a heat step never undershoots the coolant
    np.testing.assert_allclose(d.ad @ np.full(n, 40.0) + d.bb[:, 0] * 40.0, 40.0, atol=1e-9)
    x = np.full(n, 25.0)
    for _ in range(50):
        x = d.ad @ x + d.bq[:, 0] * 5.0 + d.bb[:, 0] * 25.0
        assert np.all(x >= 25.0 - 1e-9) and np.all(np.isfinite(x))
    # after many steps: the analytic steady state (5 W into node 0)
    steady = np.linalg.solve(
        net.laplacian_w_k(), np.eye(n)[0] * 5.0 + 25.0 * net.boundary_matrix_w_k()[:, 0]
    )
    if dt >= 1e3:
        for _ in range(2000):
            x = d.ad @ x + d.bq[:, 0] * 5.0 + d.bb[:, 0] * 25.0
        np.testing.assert_allclose(x, steady, rtol=1e-6)


def test_discretisation_matches_fine_euler(params: MotorThermalParameters) -> None:
    """One exact 2 s step equals the ODE integrated with a tiny explicit Euler step."""
    net = derive_tooth_network(params).network
    d = discretise(net, 2.0)
    lap = net.laplacian_w_k()
    cinv = 1.0 / np.asarray(net.capacitance_j_k)
    gb = net.boundary_matrix_w_k()[:, 0]
    x0 = np.linspace(60.0, 30.0, net.n_nodes)
    q = np.asarray(net.loss_share) * 40.0
    x = x0.copy()
    h = 2e-5
    for _ in range(int(2.0 / h)):
        x = x + h * cinv * (-lap @ x + q + gb * 25.0)
    np.testing.assert_allclose(d.ad @ x0 + d.bq @ q + d.bb[:, 0] * 25.0, x, atol=2e-3)


def test_generated_step_equals_matrix_step(params: MotorThermalParameters) -> None:
    model = MotorThermalModel(params, 0.01, 30.0)
    other = MotorThermalModel(params, 0.01, 30.0)
    pair = MotorThermalPair(model, other)
    net = model.network
    a, b = net.copper_coefficients()
    x = np.full(net.n_nodes, 30.0)
    for k in range(500):
        i = 150.0 + 20.0 * math.sin(k / 30.0)
        q = i * i * (a + b * x)
        x = model.discrete.ad @ x + model.discrete.bq @ q + model.discrete.bb[:, 0] * 35.0
        pair.step(i, 35.0, 0.5 * i, 35.0)
    np.testing.assert_allclose(model.temps_c, x, rtol=1e-12)
    assert other.hottest_temp_c < model.hottest_temp_c
    assert model.winding_temp_c == model.hottest_temp_c
    assert model.model_health_c(model.sensor_temp_c + 3.0) == pytest.approx(3.0)
    # whole-motor copper loss = 3 R_phase(T) I² summed over the sections
    r_phase = 0.015 * (1 + 0.00393 * (model.winding_mean_temp_c - 20.0))
    assert model.copper_loss_w(100.0) == pytest.approx(3 * r_phase * 100.0**2, rel=1e-9)


def test_dti_peak_to_rms_conversion(params: MotorThermalParameters) -> None:
    conv = params.current
    assert conv.rms_from_peak_a(-200.0) == pytest.approx(
        200.0 / math.sqrt(2) * conv.pwm_ripple_factor
    )
    rippled = replace(conv, pwm_ripple_factor=1.05)
    assert rippled.rms_from_peak_a(100.0) == pytest.approx(100.0 / math.sqrt(2) * 1.05)


def test_runtime_package_imports_neither_scipy_nor_sim_harness() -> None:
    import subprocess
    import sys

    code = (
        "import sys, controller.thermal;"
        "bad = [m for m in sys.modules if m.startswith(('scipy', 'sim_harness', 'matplotlib'))];"
        "print(bad); raise SystemExit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
