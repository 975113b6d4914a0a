"""tools/experiments/surface_concentration.py: the concentration term's physics, its sign in the
error, recovery of a hidden state from a synthetic record, the current lag and charge ramp
(identity at τ_lag → 0 / ρ = 1, causality, charge-only action, recovery of hidden values), the
bad-input contract, and (with ../shared/data) that its 'file RMSE' is validate's figure."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from tests.conftest import REPO, load_experiment

if TYPE_CHECKING:
    from controller.battery.params import CellParameters
    from controller.battery.tables import Table2D
    from sim_harness.datasets.loaders import CellRecord

TOOL = REPO / "tools" / "experiments" / "surface_concentration.py"
PARAMS_2RC = REPO / "config" / "cells" / "panasonic_18650pf_2rc.json"


sc = load_experiment("surface_concentration")


def _ocv_table() -> Table2D:
    """Smooth OCV with a steep end of discharge: 3.0 + 1.2 z − 0.35 e^(−z / 0.03) [V]."""
    from controller.battery.tables import Table2D

    z = np.linspace(0.0, 1.0, 201)
    v = 3.0 + 1.2 * z - 0.35 * np.exp(-z / 0.03)
    return Table2D(z, [25.0], v.reshape(-1, 1))


def test_no_state_is_no_term() -> None:
    t = np.arange(100.0)
    term = sc.concentration_term_v(_ocv_table(), t, np.ones(100), np.full(100, 0.5),
                                   np.full(100, 25.0), [])
    assert np.all(term == 0.0)


def test_steady_term_is_the_linear_drop_in_mid_soc_and_grows_at_the_knee() -> None:
    ocv = _ocv_table()
    n = 2000
    t = np.arange(n, dtype=float)
    kappa_h, tau_s = 0.01, 50.0
    c_rate = np.full(n, 1.0)
    temp = np.full(n, 25.0)
    mid = sc.concentration_term_v(ocv, t, c_rate, np.full(n, 0.6), temp, [(kappa_h, tau_s)])
    # after 40 τ the surface drop is κ·C = 0.01; the OCV slope at 0.6 is 1.2 V per unit
    assert mid[-1] == pytest.approx(-1.2 * kappa_h, rel=1e-3)
    assert mid[0] == 0.0 and mid[50] < 0.0  # discharge lowers the felt OCV, first-order rise
    assert mid[50] == pytest.approx(-1.2 * kappa_h * (1 - np.exp(-1.0)), rel=2e-2)
    knee = sc.concentration_term_v(ocv, t, c_rate, np.full(n, 0.04), temp, [(kappa_h, tau_s)])
    assert knee[-1] < 3.0 * mid[-1]  # the same surface drop costs > 3× the voltage at the knee
    # charge raises it, and two states add their drops
    chg = sc.concentration_term_v(ocv, t, -c_rate, np.full(n, 0.6), temp, [(kappa_h, tau_s)])
    assert chg[-1] == pytest.approx(1.2 * kappa_h, rel=1e-3)
    two = sc.concentration_term_v(ocv, t, c_rate, np.full(n, 0.6), temp,
                                  [(kappa_h, tau_s), (kappa_h, 5 * tau_s)])
    assert two[-1] == pytest.approx(2 * mid[-1], rel=1e-3)


def _synthetic_record(kappa_h: float, tau_s: float) -> tuple[CellRecord, CellParameters]:
    """1 s record on the pulse-test 2RC file: a 1 C / 2 C / rest / 0.5 C charge pattern down to
    SoC ≈ 0.08, voltage = the file's model + the concentration term of (κ, τ)."""
    from controller.battery.ecm import simulate
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.loaders import CellRecord

    params = load_cell_parameters(PARAMS_2RC)
    q_ah = float(params.capacity_ah(25.0))
    pattern = np.repeat([1.0, 2.0, 0.0, -0.5, 1.5, 0.0], [120, 40, 60, 30, 60, 40]) * q_ah
    n = 4200
    current = np.resize(pattern, n)
    t = np.arange(n, dtype=float)
    temp = np.full(n, 25.0)
    sim = simulate(params, t, current, temp, 1.0)
    c_rate = current / q_ah
    term = sc.concentration_term_v(params.ocv_v, t, c_rate, sim.soc, temp, [(kappa_h, tau_s)])
    return CellRecord(name="synthetic", source=Path("synthetic.csv"), sha256="0" * 64,
                      time_s=t, current_a=current, voltage_v=sim.voltage_v + term,
                      temperature_c=temp, soc=sim.soc, ambient_c=25.0), params


def test_error_carries_the_term_with_the_right_sign() -> None:
    record, params = _synthetic_record(0.04, 60.0)
    zero = np.zeros(1 + params.n_rc)
    with_state = sc.model_error_v(params, record, zero, [(0.04, 60.0)])
    assert np.max(np.abs(with_state)) < 1e-9
    without = sc.model_error_v(params, record, zero, [])
    assert np.max(without) > 0.05  # the file alone sits above the depleted cell


def test_fit_recovers_a_hidden_state() -> None:
    record, params = _synthetic_record(0.04, 60.0)
    x = sc.fit(params, [record], 1)
    scales, states = sc.unpack(x, 1 + params.n_rc, 1)
    (kappa_h, tau_s), = states
    assert kappa_h == pytest.approx(0.04, rel=0.05)
    assert tau_s == pytest.approx(60.0, rel=0.1)
    assert np.allclose(np.exp(scales), 1.0, atol=0.05)
    assert sc.rmse_mv(sc.model_error_v(params, record, scales, states)) < 0.5


PARAMS_DIAGNOSED = REPO / "config" / "cells" / "panasonic_18650pf_diagnosed.json"


def _effects_record(lag_s: float | None, rho: tuple[float, float] | None,
                    current_a: np.ndarray | None = None) -> tuple[CellRecord, CellParameters]:
    """As _synthetic_record, on the diagnosed file (charge-transfer branches), voltage = the
    tool's model with the current lag and/or charge ramp (no concentration state)."""
    from controller.battery.ecm import simulate
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.loaders import CellRecord
    from sim_harness.validate.runner import open_loop

    params = load_cell_parameters(PARAMS_DIAGNOSED)
    q_ah = float(params.capacity_ah(25.0))
    if current_a is None:
        pattern = np.repeat([1.0, 2.0, 0.0, -0.5, 1.5, 0.0], [120, 40, 60, 30, 60, 40]) * q_ah
        current_a = np.resize(pattern, 4200)
    n = current_a.size
    t = np.arange(n, dtype=float)
    temp = np.full(n, 25.0)
    sim = simulate(params, t, current_a, temp, 1.0)
    record = CellRecord(name="synthetic", source=Path("synthetic.csv"), sha256="0" * 64,
                        time_s=t, current_a=current_a, voltage_v=sim.voltage_v,
                        temperature_c=temp, soc=sim.soc, ambient_c=25.0)
    voltage_v = sc.effects_voltage_v(params, open_loop(params, record), lag_s, rho)
    return dataclasses.replace(record, voltage_v=voltage_v), params


def test_vanishing_lag_and_unit_ramp_are_the_plain_model() -> None:
    record, params = _effects_record(None, None)
    x = np.log([1.1, 0.9, 1.2, 0.8])
    states = [(0.02, 300.0)]
    plain = sc.model_error_v(params, record, x, states)
    assert np.max(np.abs(plain)) > 1e-3  # the scales and the state do change the model
    with_effects = sc.model_error_v(params, record, x, states, 1e-7, (1.0, 1.0))
    assert np.max(np.abs(with_effects - plain)) < 1e-12
    assert np.max(np.abs(sc.model_error_v(params, record, np.zeros(4), []))) < 1e-12


def test_lag_is_causal_and_first_order() -> None:
    t = np.arange(0.0, 10.0, 0.01)
    step = np.where(t >= 2.0, 3.0, 0.0)
    y = sc.lagged_current_a(t, step, 0.5)
    assert np.all(y[t < 2.0] == 0.0)  # nothing before the step
    assert y[np.searchsorted(t, 2.5)] == pytest.approx(3.0 * (1 - np.exp(-1.0)), rel=0.03)
    assert np.all(np.diff(y) >= 0.0) and y[-1] == pytest.approx(3.0, rel=1e-6)


def test_lag_softens_a_discharge_step_and_ramp_acts_on_charge_only() -> None:
    record, params = _effects_record(None, None)
    plain = sc.model_error_v(params, record, np.zeros(4), [])  # 0: record is the plain model
    lagged = sc.model_error_v(params, record, np.zeros(4), [], 5.0, None)
    i = record.current_a
    k = int(np.argmax(np.diff(i) > 0.0)) + 1  # first step up in discharge current
    assert abs(plain[k]) < 1e-12 and lagged[k] > 1e-3  # the lagged model drops less at once
    ramped = sc.model_error_v(params, record, np.zeros(4), [], None, (0.3, 0.6))
    first_charge = int(np.argmax(i < 0.0))
    assert np.max(np.abs(ramped[:first_charge])) < 1e-12  # untouched before any charge
    assert ramped[first_charge] < -1e-3  # less rise on charge: the model sits below
    # a discharge-only record: the ramp changes nothing at all
    q_ah = float(params.capacity_ah(25.0))
    dis, _ = _effects_record(None, None, np.resize(np.repeat([1.0, 2.0, 0.0], [60, 30, 30]) * q_ah,
                                                  3000))
    assert np.max(np.abs(sc.model_error_v(params, dis, np.zeros(4), [], None, (0.3, 0.6)))) \
        < 1e-12


def test_fit_recovers_a_hidden_lag() -> None:
    record, params = _effects_record(0.5, None)  # inside the bounds (0.01–2 s)
    x = sc.fit(params, [record], 0, lag=True)
    lag_s, rho = sc.unpack_effects(x, 1 + params.n_rc, 0, True, False)
    assert rho is None and lag_s == pytest.approx(0.5, rel=0.05)
    assert np.allclose(np.exp(x[:4]), 1.0, atol=0.05)


def test_fit_recovers_a_hidden_charge_ramp() -> None:
    record, params = _effects_record(None, (0.4, 0.9))
    x = sc.fit(params, [record], 0, ramp=True)
    lag_s, rho = sc.unpack_effects(x, 1 + params.n_rc, 0, False, True)
    assert lag_s is None and rho is not None
    assert rho[0] == pytest.approx(0.4, abs=0.05) and rho[1] == pytest.approx(0.9, abs=0.05)


def test_unpack_effects_with_lag_and_ramp_together() -> None:
    n_tables, n_states = 4, 1
    x = np.array([0.0] * n_tables + [np.log(0.05), np.log(30.0)]
                 + [np.log(0.3), np.log(0.4), np.log(0.9)])
    lag_s, rho = sc.unpack_effects(x, n_tables, n_states, True, True)
    assert lag_s == pytest.approx(0.3) and rho == pytest.approx((0.4, 0.9))
    _, states = sc.unpack(x, n_tables, n_states)
    assert states == [pytest.approx((0.05, 30.0))]


def test_concentration_state_sees_the_lagged_current() -> None:
    from sim_harness.validate.runner import open_loop

    record, params = _effects_record(None, None)
    states = [(0.03, 60.0)]
    lag_s = 1.5
    zero = np.zeros(1 + params.n_rc)
    term = (sc.model_error_v(params, record, zero, states, lag_s, None)
            - sc.model_error_v(params, record, zero, [], lag_s, None))
    run = open_loop(params, record)
    lagged = sc.lagged_current_a(record.time_s, record.current_a, lag_s)
    expect = sc.concentration_term_v(params.ocv_v, record.time_s,
                                     lagged / float(params.capacity_ah(25.0)), run.sim.soc,
                                     record.temperature_c, states)[run.mask]
    assert np.max(np.abs(term - expect)) < 1e-12
    unlagged = sc.concentration_term_v(params.ocv_v, record.time_s,
                                       record.current_a / float(params.capacity_ah(25.0)),
                                       run.sim.soc, record.temperature_c, states)[run.mask]
    assert np.max(np.abs(term - unlagged)) > 1e-4  # the lag does reach the state


def test_ramp_leaves_the_slow_branch_alone() -> None:
    """ρ scales R0 and the charge-transfer branches only: what it changes does not depend on
    the resistance of the file's third (10⁴ s) branch."""
    from controller.battery.tables import Table2D
    from sim_harness.validate.runner import open_loop

    record, params = _effects_record(None, None)
    assert params.extensions is not None and params.extensions.ct_branches == 2
    assert params.n_rc == 3
    slow = params.r_rc_ohm[2]
    tripled = Table2D(slow.soc_grid, slow.temp_grid_c, np.asarray(slow.values) * 3.0)
    heavier = dataclasses.replace(params, r_rc_ohm=(*params.r_rc_ohm[:2], tripled))

    def ramp_change(p: CellParameters) -> np.ndarray:
        run = open_loop(p, record)
        return np.asarray(sc.effects_voltage_v(p, run, None, (0.3, 0.6))
                          - sc.effects_voltage_v(p, run, None, None))

    base = ramp_change(params)
    assert np.max(np.abs(base)) > 1e-3
    assert np.max(np.abs(ramp_change(heavier) - base)) < 1e-12


def test_restated_equations_carry_gain_offset_and_hysteresis() -> None:
    """effects_voltage_v without lag and ramp is simulate's voltage, also with a current
    sensor gain and offset and a hysteresis state (which the shipped file does not use)."""
    from sim_harness.validate.runner import open_loop

    record, params = _effects_record(None, None)
    assert params.extensions is not None
    ext = dataclasses.replace(params.extensions, current_gain=1.03, current_offset_a=0.02,
                              hysteresis_v=0.01, hysteresis_rate=30.0)
    p = dataclasses.replace(params, extensions=ext)
    run = open_loop(p, record)
    plain = np.asarray(run.sim.voltage_v)
    assert np.max(np.abs(plain - record.voltage_v)) > 1e-3  # the changes do matter
    assert np.max(np.abs(sc.effects_voltage_v(p, run, None, None) - plain)) < 1e-12


def test_missing_params_file_is_one_line_exit_2(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, str(TOOL), "--params", str(tmp_path / "absent.json")],
        cwd=REPO, capture_output=True, text=True, timeout=60, check=False,
    )
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "absent.json" in lines[0], out.stderr


def _data_or_skip() -> None:
    from sim_harness.datasets.registry import PANASONIC, default_data_dir

    root = default_data_dir()
    if root is None or not (root / PANASONIC).is_dir():
        pytest.skip("../shared/data/panasonic-18650pf not present (set POWERCTL_DATA)")


@pytest.mark.data
@pytest.mark.parametrize(("cal", "named"), [("Cycle_9", "Cycle_9"), (",", "no cycle given")])
def test_bad_cal_is_one_line_exit_2(cal: str, named: str) -> None:
    _data_or_skip()
    out = subprocess.run(
        [sys.executable, str(TOOL), "--params", str(PARAMS_2RC), "--cal", cal],
        cwd=REPO, capture_output=True, text=True, timeout=120, check=False,
    )
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and named in lines[0], out.stderr


@pytest.mark.data
def test_file_rmse_is_validates() -> None:
    _data_or_skip()
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.loaders import load_record
    from sim_harness.validate.runner import ValidationOptions, validate_record
    from sim_harness.validate.settings import make_settings

    params = load_cell_parameters(PARAMS_2RC)
    files, registry = sc.drive_cycle_files(25.0)
    record = load_record(next(f for f in files if "25degC_Cycle_1_" in f.name), registry)
    err = sc.model_error_v(params, record, np.zeros(1 + params.n_rc), [])
    ref = validate_record(params, record, make_settings(None, {}),
                          ValidationOptions(run_ekf=False))
    assert sc.rmse_mv(err) == pytest.approx(ref.voltage["rmse"], abs=0.05)
