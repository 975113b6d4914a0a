"""The end-of-discharge effects of the cell model (surface concentration, current lag, charge
ramp): file keys and their one-line errors, physics and sign, one implementation in every path
(``EcmCell`` = ``simulate``, the EKF's unrolled and generic paths = the filterpy reference), the
limits' horizon prediction, and the compiled build equal to the sources."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.battery.ecm import EcmCell, predict_terminal_voltage, simulate
from controller.battery.ekf import EkfSettings, SocEkf
from controller.battery.extensions import CellExtensions
from controller.battery.params import (
    CellParameters,
    load_cell_parameters,
    parameters_from_dict,
    parameters_to_dict,
)
from controller.errors import DataError
from controller.limits.battery_limits import BatteryHorizonSolver
from sim_harness.diagnose.battery import CellData
from sim_harness.diagnose.synthetic import battery_pair
from tests.both_builds import stdout_of_both_builds
from tests.conftest import REPO, stepped_cell_voltage

CELLS = REPO / "config" / "cells"
SETTINGS = EkfSettings(soc_process_noise=1e-5, rc_process_noise_v=1e-4, voltage_noise_v=0.003,
                       initial_soc_sigma=0.2, initial_rc_sigma_v=0.02)
#: every end-of-discharge effect on (sizes like the 25 °C Panasonic fits: κ 0.05 h, τ 35 s,
#: τ_lag 0.11 s, ρ 0.35 → 0.9 below SoC 0.2; κ_s, τ_s thermally activated, E_d/R 3000 K)
ALL = {"surface_drop_s": 180.0, "surface_tau_s": 35.0, "surface_activation_k": 3000.0,
       "current_lag_s": 0.11,
       "charge_r0_ratio": 0.9, "charge_r0_ratio_empty": 0.35, "charge_r0_ramp_soc": 0.2}


def _with(params: CellParameters, **kw: Any) -> CellParameters:
    ext = params.extensions or CellExtensions()
    return replace(params, extensions=replace(ext, **kw))


def _pair(hidden: tuple[str, ...] = (), seed: int = 3,
          duration_s: float = 1500.0) -> tuple[CellParameters, CellData]:
    pair = battery_pair(seed=seed, hidden=hidden, duration_s=duration_s)
    return pair.truth, pair.cal


# ----------------------------------------------------------------------------- the file keys
@pytest.mark.parametrize(("key", "value", "named"), [
    ("surface_drop_s", 100.0, "surface_tau_s must be ≥ 0.001 s when surface_drop_s > 0"),
    ("surface_tau_s", -1.0, "surface_tau_s must be ≥ 0"),
    ("current_lag_s", -0.1, "current_lag_s must be ≥ 0"),
    ("charge_r0_ramp_soc", 1.5, "charge_r0_ramp_soc must be 0"),
    ("charge_r0_ratio_empty", 0.0, "charge_r0_ratio_empty must be > 0"),
    ("current_lag_s", "fast", "current_lag_s must be a number"),
    ("surface_drop_s", math.inf, "surface_drop_s must be finite"),
    ("surface_activation_k", -100.0, "surface_activation_k must be 0 (off) or an E_d/R"),
    ("surface_activation_k", 3e4, "surface_activation_k must be 0 (off) or an E_d/R"),
    ("surface_activation_k", 2000.0, "surface_activation_k needs surface_drop_s > 0"),
])
def test_bad_keys_are_one_line_errors(key: str, value: object, named: str) -> None:
    data = parameters_to_dict(load_cell_parameters(CELLS / "panasonic_18650pf_2rc.json"))
    data["extensions"] = {key: value}
    with pytest.raises(DataError) as exc:
        parameters_from_dict(data, "cell.json")
    msg = str(exc.value)
    assert "\n" not in msg and "cell.json" in msg and named in msg, msg


def test_keys_round_trip_and_a_file_without_them_is_written_as_before() -> None:
    shipped = load_cell_parameters(CELLS / "panasonic_18650pf_diagnosed.json")
    raw = json.loads((CELLS / "panasonic_18650pf_diagnosed.json").read_text())
    assert parameters_to_dict(shipped)["extensions"] == raw["extensions"]
    p = _with(shipped, **ALL)
    again = parameters_from_dict(json.loads(json.dumps(parameters_to_dict(p))), "x")
    assert again.extensions == p.extensions
    assert again.extensions is not None and again.extensions.has_surface


# ----------------------------------------------------------------------------- physics and sign
def _constant_run(p: CellParameters, current_a: float, n: int, soc0: float,
                  dt: float = 1.0) -> object:
    t = np.arange(n, dtype=float) * dt
    return simulate(p, t, np.full(n, current_a), np.full(n, 25.0), soc0)


def test_surface_drop_is_first_order_towards_kappa_c_rate_and_charge_reverses_it() -> None:
    p0, _ = _pair()
    q = float(p0.capacity_ah(25.0))
    kappa_s, tau_s = 180.0, 35.0
    p = _with(p0, surface_drop_s=kappa_s, surface_tau_s=tau_s)
    i = 1.5 * q  # 1.5 C
    sim = _constant_run(p, i, 600, 0.9)
    dz = sim.surface_soc_drop  # type: ignore[attr-defined]
    target = kappa_s * i / (3600.0 * q)
    assert dz[0] == 0.0 and dz[-1] == pytest.approx(target, rel=1e-6)
    k_tau = round(tau_s)
    assert dz[k_tau] == pytest.approx(target * (1.0 - math.exp(-1.0)), rel=1e-9)
    chg = _constant_run(p, -i, 600, 0.5).surface_soc_drop  # type: ignore[attr-defined]
    assert chg[-1] == pytest.approx(-target, rel=1e-6)  # surface above the bulk on charge
    # the voltage: the OCV at the surface SoC, below the plain model's on discharge
    plain = _constant_run(p0, i, 600, 0.9)
    gap = sim.voltage_v - plain.voltage_v  # type: ignore[attr-defined]
    z = plain.soc  # type: ignore[attr-defined]
    expect = p0.ocv_v.evaluate(z - dz, np.full(z.size, 25.0)) - p0.ocv_v.evaluate(
        z, np.full(z.size, 25.0))
    np.testing.assert_allclose(gap, expect, atol=1e-12)
    assert np.all(gap[1:] < 0.0)


def test_surface_activation_scales_kappa_and_tau_by_one_arrhenius_factor() -> None:
    """κ_s and τ_s × exp(E_d/R (1/T − 1/T₂₅)): at 25 °C the state is the one without the
    activation, at 0 °C both the steady drop and the time constant grow by the same factor;
    the factor is clamped to −40 … 80 °C and a nan temperature takes the cold end."""
    from controller.battery.extension_state import surface_factor

    p0, _ = _pair()
    q = float(p0.capacity_ah(25.0))
    kappa_s, tau_s, act_k = 180.0, 35.0, 3000.0
    plain = _with(p0, surface_drop_s=kappa_s, surface_tau_s=tau_s)
    hot = _with(plain, surface_activation_k=act_k)
    i, n = 1.5 * q, 2000
    t = np.arange(n, dtype=float)
    at25 = simulate(hot, t, np.full(n, i), np.full(n, 25.0), 0.95).surface_soc_drop
    ref = simulate(plain, t, np.full(n, i), np.full(n, 25.0), 0.95).surface_soc_drop
    assert at25 is not None and ref is not None
    np.testing.assert_allclose(at25, ref, rtol=1e-12, atol=0.0)
    f = math.exp(act_k * (1.0 / 273.15 - 1.0 / 298.15))
    assert surface_factor(act_k, 0.0) == pytest.approx(f, rel=1e-14) and f > 2.5
    cold = simulate(hot, t, np.full(n, i), np.full(n, 0.0), 0.95).surface_soc_drop
    assert cold is not None
    q0 = float(p0.capacity_ah(0.0))
    target = kappa_s * f * i / (3600.0 * q0)
    assert cold[-1] == pytest.approx(target, rel=1e-6)
    k_tau = round(tau_s * f)
    assert cold[k_tau] == pytest.approx(target * (1.0 - math.exp(-k_tau / (tau_s * f))),
                                        rel=1e-9)
    assert surface_factor(act_k, -100.0) == surface_factor(act_k, -40.0)
    assert surface_factor(act_k, 200.0) == surface_factor(act_k, 80.0)
    assert surface_factor(act_k, math.nan) == surface_factor(act_k, -40.0)
    assert surface_factor(0.0, -30.0) == 1.0


def test_the_same_surface_drop_costs_more_voltage_near_empty() -> None:
    p0 = load_cell_parameters(CELLS / "panasonic_18650pf_2rc.json")
    q = float(p0.capacity_ah(25.0))
    p = _with(p0, surface_drop_s=180.0, surface_tau_s=35.0)
    cost = {}
    for soc0 in (0.6, 0.08):
        a = _constant_run(p, q, 200, soc0).voltage_v  # type: ignore[attr-defined]
        b = _constant_run(p0, q, 200, soc0).voltage_v  # type: ignore[attr-defined]
        cost[soc0] = float(b[-1] - a[-1])
    assert cost[0.08] > 2.0 * cost[0.6] > 0.0, cost


def test_lag_is_causal_first_order_and_settled_at_the_start() -> None:
    p0, _ = _pair()
    tau = 0.5
    p = _with(p0, current_lag_s=tau)
    t = np.arange(0.0, 10.0, 0.01)
    step = np.where(t >= 2.0, 3.0, 1.0)
    sim = simulate(p, t, step, np.full(t.size, 25.0), 0.8)
    i = sim.cell_current_a
    assert i is not None and np.allclose(i[t < 2.0], 1.0, rtol=0.0, atol=1e-12)  # settled
    k = int(np.searchsorted(t, 2.5))
    assert i[k] == pytest.approx(3.0 - 2.0 * math.exp(-(t[k] - 1.99) / tau), rel=1e-9)
    assert np.all(np.diff(i) >= -1e-12) and i[-1] == pytest.approx(3.0, rel=1e-6)
    # a lagged step drops less at once than the plain model
    plain = simulate(p0, t, step, np.full(t.size, 25.0), 0.8).voltage_v
    j = int(np.argmax(t >= 2.0))
    assert sim.voltage_v[j] - plain[j] > 1e-3
    # constant current: the lag changes nothing
    flat = np.full(t.size, 2.0)
    np.testing.assert_allclose(simulate(p, t, flat, np.full(t.size, 25.0), 0.8).voltage_v,
                               simulate(p0, t, flat, np.full(t.size, 25.0), 0.8).voltage_v,
                               atol=1e-12)


def test_charge_ramp_acts_on_charge_only_and_follows_soc() -> None:
    p0, d = _pair()
    p = _with(p0, charge_r0_ratio=0.9, charge_r0_ratio_empty=0.35, charge_r0_ramp_soc=0.2)
    ext = p.extensions
    assert ext is not None
    from controller.battery.extension_state import ExtensionState

    state = ExtensionState(ext)
    assert state.charge_ratio(0.0) == pytest.approx(0.35)
    assert state.charge_ratio(0.1) == pytest.approx(0.625)
    assert state.charge_ratio(0.5) == pytest.approx(0.9)
    dis = np.abs(d.current_a)
    a = simulate(p, d.time_s, dis, d.temperature_c, 0.9).voltage_v
    b = simulate(p0, d.time_s, dis, d.temperature_c, 0.9).voltage_v
    assert np.max(np.abs(a - b)) < 1e-12  # discharge only: untouched
    # on charge the rise is ρ(z)·R0·i: less at low SoC than at high SoC
    r0 = float(p0.r0_ohm(0.5, 25.0))
    rise = {}
    for soc in (0.05, 0.6):
        with_ramp, plain = EcmCell(p, soc), EcmCell(p0, soc)
        rise[soc] = with_ramp.terminal_voltage(-3.0, 25.0) - plain.terminal_voltage(-3.0, 25.0)
        rho = state.charge_ratio(soc)
        assert rise[soc] == pytest.approx((rho - 1.0) * r0 * 3.0, rel=1e-9)
    assert rise[0.05] < rise[0.6] < 0.0


@pytest.mark.parametrize("hidden", [(), ("ocv_hysteresis", "current_dependent_resistance",
                                         "current_sensor_offset", "slow_diffusion")])
def test_stepped_cell_equals_simulate_with_every_effect(hidden: tuple[str, ...]) -> None:
    p0, d = _pair(hidden)
    p = _with(p0, **ALL)
    sim = simulate(p, d.time_s, d.current_a, d.temperature_c, 0.3)
    v, cell = stepped_cell_voltage(p, d, 0.3)
    np.testing.assert_allclose(v, sim.voltage_v, atol=1e-9)
    assert sim.surface_soc_drop is not None
    assert cell.surface_soc_drop == pytest.approx(float(sim.surface_soc_drop[-1]), abs=1e-12)
    assert np.ptp(sim.surface_soc_drop) > 0.05  # the state moved
    # and they differ from the model without the effects
    assert np.max(np.abs(sim.voltage_v - simulate(p0, d.time_s, d.current_a, d.temperature_c,
                                                  0.3).voltage_v)) > 0.02


# ----------------------------------------------------------------------------- EKF = filterpy
@pytest.mark.parametrize(("hidden", "generic"), [
    ((), False),  # 1RC, unrolled
    (("second_rc", "charge_direction_resistance"), False),  # 2RC, unrolled
    (("second_rc", "slow_diffusion", "current_dependent_resistance"), True),  # generic path
])
def test_ekf_equals_filterpy_with_the_effects(hidden: tuple[str, ...], generic: bool) -> None:
    from sim_harness.validate.filterpy_reference import FilterpySocEkf

    p0, d = _pair(hidden, seed=9, duration_s=1200.0)
    p = _with(p0, **ALL)
    ours, ref = SocEkf(p, SETTINGS, 0.6), FilterpySocEkf(p, SETTINGS, 0.6)
    assert ours._generic is generic
    worst = 0.0
    for k in range(1, d.n):
        args = (float(d.current_a[k]), float(d.voltage_v[k]), float(d.temperature_c[k]),
                float(d.time_s[k] - d.time_s[k - 1]))
        valid = not (300 <= k < 330)
        ours.step(*args, voltage_valid=valid)
        ref.step(*args, voltage_valid=valid)
        worst = max(worst, abs(ours.soc - ref.soc),
                    max(abs(a - b) for a, b in zip(ours.v_rc_v, ref.v_rc_v, strict=True)),
                    float(np.max(np.abs(np.asarray(ours.p) - ref.covariance))))
        if valid:
            assert ours.nis == pytest.approx(ref.nis, rel=1e-7, abs=1e-9)
    assert worst < 1e-9, worst
    assert abs(ours.surface_soc_drop) > 0.0


def test_ekf_with_the_surface_state_tracks_a_depleted_cell_better() -> None:
    """Data from a cell with a surface-concentration state and a lag, down to SoC ≈ 0.05: the EKF
    that runs the effects tracks SoC closer than the same EKF without them."""
    p0, d = _pair(seed=8, duration_s=1500.0)
    p = _with(p0, surface_drop_s=300.0, surface_tau_s=40.0, current_lag_s=0.3)
    soc0 = 0.38
    truth = simulate(p, d.time_s, d.current_a, d.temperature_c, soc0)
    assert truth.soc.min() < 0.1
    err = {}
    for name, model in (("with", p), ("without", p0)):
        ekf = SocEkf(model, SETTINGS, soc0 + 0.1)
        out = []
        for k in range(1, d.n):
            ekf.step(float(d.current_a[k]), float(truth.voltage_v[k]), float(d.temperature_c[k]),
                     float(d.time_s[k] - d.time_s[k - 1]))
            out.append(ekf.soc)
        late = slice(d.n // 3, None)
        err[name] = float(np.sqrt(np.mean((np.asarray(out) - truth.soc[1:])[late] ** 2)))
    assert err["with"] < 0.005 and err["with"] < 0.5 * err["without"], err


def test_ekf_restart_forgets_the_surface_state_and_the_lag() -> None:
    p0, _ = _pair()
    ekf = SocEkf(_with(p0, **ALL), SETTINGS, 0.8)
    for _ in range(1, 200):
        ekf.step(5.0, 3.6, 25.0, 1.0)
    assert ekf.surface_soc_drop > 0.0
    ekf.reset(0.5)
    assert ekf.surface_soc_drop == 0.0


# ----------------------------------------------------------------------------- limits horizon
def test_horizon_prediction_is_one_exact_step_with_the_surface_state() -> None:
    p = _with(load_cell_parameters(CELLS / "samsung_inr21700_50e.json"),
              surface_drop_s=180.0, surface_tau_s=35.0)
    v_rc = [0.02, 0.01]
    cell = EcmCell(p, 0.3, v_rc)
    cell.step(12.0, 10.0, 5.0)  # a surface drop to start from
    dz0 = cell.surface_soc_drop
    soc0, v0 = cell.soc, list(cell.v_rc_v)
    cell.step(12.0, 10.0, 30.0)
    expect = cell.terminal_voltage(12.0, 10.0)
    got = predict_terminal_voltage(p, soc0, v0, 12.0, 10.0, 30.0, dz0)
    assert got == pytest.approx(expect, abs=1e-12)
    plain = predict_terminal_voltage(replace(p, extensions=None), soc0, v0, 12.0, 10.0, 30.0)
    assert got < plain - 1e-3


def test_limit_solver_predicts_the_surface_ocv_at_both_points() -> None:
    """A cell whose tables do not vary with SoC: the solver's two points are the exact model."""
    p0, _ = _pair()
    p = _with(p0, surface_drop_s=300.0, surface_tau_s=40.0)
    solver = BatteryHorizonSolver(p)
    soc, dz0, i, h = 0.25, 0.02, 6.0, 10.0
    v_start, v_end, _, _ = solver.prediction(soc, 25.0, [0.004], i, h, 0.0, dz0)
    cell = EcmCell(p, soc, [0.004])
    cell._ext.surface_drop = dz0  # type: ignore[union-attr]
    assert v_start == pytest.approx(cell.terminal_voltage(i, 25.0), abs=1e-9)
    cell.step(i, 25.0, h)
    assert v_end == pytest.approx(cell.terminal_voltage(i, 25.0), abs=1e-9)


@pytest.mark.parametrize("temp_c", [0.0, -20.0, 25.0])
def test_limit_solver_carries_the_surface_activation(temp_c: float) -> None:
    """With ``surface_activation_k`` the solver's two points are the exact model at every
    temperature (κ_s, τ_s at the slice's temperature), and in the cold the larger drop gives
    the lower end-of-horizon voltage."""
    p0, _ = _pair()
    p = _with(p0, surface_drop_s=300.0, surface_tau_s=40.0, surface_activation_k=3000.0)
    solver = BatteryHorizonSolver(p)
    soc, dz0, i, h = 0.25, 0.02, 6.0, 10.0
    v_start, v_end, _, _ = solver.prediction(soc, temp_c, [0.004], i, h, 0.0, dz0)
    cell = EcmCell(p, soc, [0.004])
    cell._ext.surface_drop = dz0  # type: ignore[union-attr]
    assert v_start == pytest.approx(cell.terminal_voltage(i, temp_c), abs=1e-9)
    cell.step(i, temp_c, h)
    assert v_end == pytest.approx(cell.terminal_voltage(i, temp_c), abs=1e-9)
    assert v_end == pytest.approx(predict_terminal_voltage(p, soc, [0.004], i, temp_c, h, dz0),
                                  abs=1e-9)
    plain = BatteryHorizonSolver(_with(p, surface_activation_k=0.0))
    v_plain = plain.prediction(soc, temp_c, [0.004], i, h, 0.0, dz0)[1]
    if temp_c < 25.0:
        assert v_end < v_plain - 1e-4
    else:
        assert v_end == v_plain


def test_large_surface_term_lowers_the_discharge_limit_near_empty() -> None:
    """Near empty the surface term lowers the discharge limit (the plain prediction is
    optimistic there); in mid SoC it costs far less."""
    p0 = load_cell_parameters(CELLS / "panasonic_18650pf_2rc.json")
    p = _with(p0, surface_drop_s=400.0, surface_tau_s=30.0)
    v_min = p0.voltage_min_v
    cap = p0.max_discharge_current_a
    limits = {}
    for soc in (0.08, 0.6):
        got = []
        for params in (p, p0):
            solver = BatteryHorizonSolver(params)
            dz0 = 0.01  # drawn from recent driving
            i_lim, _ = solver.solve(soc, 25.0, [0.0, 0.0], 10.0, v_min, True, cap, 2.0, 0.01,
                                    dz0 if params is p else 0.0)
            got.append(i_lim)
        limits[soc] = got
    low_with, low_without = limits[0.08]
    mid_with, mid_without = limits[0.6]
    assert low_with < 0.8 * low_without, limits
    assert mid_without - mid_with < low_without - low_with, limits
    # and with the surface state the voltage bound holds at the limit, in the exact model
    cell = EcmCell(p, 0.08, [0.0, 0.0])
    assert cell._ext is not None
    cell._ext.surface_drop = 0.01
    cell.step(low_with, 25.0, 10.0)
    assert cell.terminal_voltage(low_with, 25.0) >= v_min - 1e-3


def test_controller_passes_the_surface_state_to_the_limits(et17_settings: object) -> None:
    from controller.limits.calculator import PackInputs, PredictiveLimitCalculator

    p0 = load_cell_parameters(CELLS / "molicel_p50b.json")
    p = _with(p0, surface_drop_s=400.0, surface_tau_s=30.0)
    calc = PredictiveLimitCalculator(et17_settings, p)  # type: ignore[arg-type]
    pack = PackInputs(fault=calc.out.discharge_reason.__class__.NONE, soc=0.2, soc_sigma=0.01,
                      v_rc_v=[0.0] * p.n_rc, model_temp_c=25.0, cell_temp_max_c=25.0,
                      cell_temp_min_c=25.0)
    rested = calc.compute(pack, [], 0.01, True).horizon_discharge_a[:]
    calc2 = PredictiveLimitCalculator(et17_settings, p)  # type: ignore[arg-type]
    pack.surface_soc_drop = 0.05
    depleted = calc2.compute(pack, [], 0.01, True).horizon_discharge_a[:]
    assert all(a <= b for a, b in zip(depleted, rested, strict=True))
    assert any(a < b for a, b in zip(depleted, rested, strict=True)), (depleted, rested)


# ----------------------------------------------------------------------------- compiled = pure
_SCRIPT = """
import json, math
import numpy as np
from dataclasses import replace
from controller.battery.ekf import EkfSettings, SocEkf
from controller.battery.params import load_cell_parameters
from controller.limits.battery_limits import BatteryHorizonSolver
import controller._compiled as c
p = load_cell_parameters('config/cells/panasonic_18650pf_diagnosed.json')
p = replace(p, extensions=replace(p.extensions, **json.loads({all!r})))
s = EkfSettings(1e-5, 1e-4, 0.003, 0.2, 0.02)
ekf = SocEkf(p, s, 0.4)
solver = BatteryHorizonSolver(p)
rng = np.random.default_rng(1)
out = []
for k in range(3000):
    i = float(rng.uniform(-3.0, 6.0))
    temp = 10.0 + 15.0 * math.sin(k / 300.0)  # the surface state's Arrhenius factor moves
    ekf.step(i, 3.5 - 0.01 * i - 1e-4 * k, temp, 0.1)
    lim = solver.solve(min(max(ekf.soc, 0.0), 1.0), temp, ekf.v_rc_v, 10.0, 2.5, True, 20.0,
                       2.0, ekf.soc_sigma, ekf.surface_soc_drop)
    out.append((ekf.soc, ekf.surface_soc_drop, ekf.nis, lim[0], lim[1]))
print(c.hot_path_is_compiled(), repr(out[-1]), hash(repr(out)))
"""


def test_compiled_build_equals_the_sources_with_the_effects() -> None:
    outputs = stdout_of_both_builds(_SCRIPT.format(all=json.dumps(ALL)), PYTHONHASHSEED="0")
    runs = [out.split(maxsplit=1) for out in outputs]
    assert runs[0][0] == "True" and runs[1][0] == "False"
    assert runs[0][1] == runs[1][1]


def test_no_new_keys_no_change(tmp_path: Path) -> None:
    """Neutral end-of-discharge keys give the very same numbers as a file without them."""
    p0, d = _pair(("current_dependent_resistance", "slow_diffusion"), seed=4, duration_s=400.0)
    neutral = _with(p0, surface_drop_s=0.0, current_lag_s=0.0, charge_r0_ramp_soc=0.0)
    a = simulate(p0, d.time_s, d.current_a, d.temperature_c, 0.7).voltage_v
    b = simulate(neutral, d.time_s, d.current_a, d.temperature_c, 0.7).voltage_v
    assert np.array_equal(a, b)
    ea, eb = SocEkf(p0, SETTINGS, 0.6), SocEkf(neutral, SETTINGS, 0.6)
    for k in range(1, d.n):
        args = (float(d.current_a[k]), float(d.voltage_v[k]), float(d.temperature_c[k]), 1.0)
        ea.step(*args)
        eb.step(*args)
    assert ea.x == eb.x and ea.p == eb.p


# ----------------------------------------------------------------------------- benchmark
def test_bench_times_every_variant_on_the_same_record() -> None:
    """The cost figures exist for every variant and cell (timings are printed, never asserted
    beyond being measured)."""
    from sim_harness.bench.end_of_discharge import (
        VARIANTS,
        bench_ekf_effects,
        table_rows,
        with_effects,
    )

    base = load_cell_parameters(CELLS / "molicel_p50b.json")
    assert with_effects(base, "plain") is base
    full = with_effects(base, "all").extensions
    assert full is not None and full.has_surface and full.has_lag and full.has_charge_ramp
    lag_only = with_effects(base, "current_lag").extensions
    assert lag_only is not None and lag_only.has_lag and not lag_only.has_surface
    out = bench_ekf_effects([CELLS / "molicel_p50b.json"], runs=1, steps=300)
    fig = out["molicel_p50b.json"]
    assert set(fig["step_us"]) == set(VARIANTS)
    assert all(fig["step_us"][v]["median"] > 0.0 for v in VARIANTS)
    labels = [r[0] for r in table_rows({"ekf": out})]
    assert any("surface concentration" in label for label in labels)


def test_validate_limits_windows_start_from_the_estimators_surface_state(tmp_path: Path) -> None:
    """``validate limits``: each window's model run starts from the EKF's surface state, so it
    equals ``EcmCell`` stepped from that state (and the state was not 0 there)."""
    import csv

    from controller.config.loader import load_settings
    from sim_harness.datasets.loaders import load_record
    from sim_harness.validate.limits import (
        LimitsOptions,
        cell_pack_settings,
        record_windows,
        run_estimator,
    )
    from sim_harness.validate.runner import ValidationOptions, mid_start_index, open_loop
    from tests.conftest import CONFIG_ET17

    params = _with(load_cell_parameters(CELLS / "panasonic_18650pf_2rc.json"),
                   surface_drop_s=200.0, surface_tau_s=40.0)
    t = np.arange(0.0, 600.0, 0.1)
    i = np.where((t % 120.0) < 80.0, 4.0, 0.0)
    sim = simulate(params, t, i, 25.0, 0.35)
    path = tmp_path / "surface.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c", "soc"])
        for sample in zip(t, i, sim.voltage_v, [25.0] * t.size, sim.soc, strict=True):
            w.writerow([f"{x:.6f}" for x in sample])
    settings = load_settings(CONFIG_ET17)
    record = load_record(path)
    windows = record_windows(params, settings, record, LimitsOptions(tick_stride=211))
    run = open_loop(params, record, ValidationOptions())
    mid = mid_start_index(run.record, run.mask, ValidationOptions().load_current_a)
    trace = run_estimator(cell_pack_settings(settings, params), params, run.record, run.soc_ref,
                          mid, 0.2)
    assert trace.surface_soc_drop is not None
    w10 = windows.horizons[10.0]
    checked = 0
    for row, tick in enumerate(w10["tick"].astype(int)):
        dz0 = float(trace.surface_soc_drop[tick])
        if dz0 <= 1e-4:
            continue
        cell = EcmCell(params, float(trace.soc[tick]), [float(x) for x in trace.v_rc_v[:, tick]])
        cell._ext.surface_drop = dz0  # type: ignore[union-attr]
        end = int(np.searchsorted(t, t[tick] + 10.0 - 1e-6))
        for m in range(tick + 1, end + 1):
            cell.step(float(i[m]), 25.0, float(t[m] - t[m - 1]))
        stepped = cell.terminal_voltage(float(i[end]), 25.0)
        assert w10["err_v"][row] == pytest.approx(stepped - record.voltage_v[end], abs=1e-9)
        checked += 1
    assert checked >= 5
