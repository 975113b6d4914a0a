"""The residual loop's end-of-discharge effects (``surface_concentration``, ``current_lag``, and
``charge_direction_ramp``, the SoC form of ``charge_direction_resistance``):
synthetic blind cases where the loop names each and sizes it, from the plain 1RC baseline and on
a given parameter file (whose resistance tables the surface state refits as one scale each), the
residual signature, and the sign of the error a missing surface state leaves."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.battery.ecm import simulate
from controller.battery.extensions import CellExtensions
from controller.battery.params import CellParameters, load_cell_parameters
from sim_harness.diagnose.battery import (
    EFFECT_REGRESSOR,
    PARAMS,
    BatteryProblem,
    CellData,
    table_scale_specs,
)
from sim_harness.diagnose.blind import SIZE_TOLERANCE
from sim_harness.diagnose.core import characterise, run_loop
from sim_harness.diagnose.synthetic import CAPACITY_AH, HIDDEN, battery_pair, ocv_table
from tests.conftest import REPO

PARAMS_2RC = REPO / "config" / "cells" / "panasonic_18650pf_2rc.json"
EFFECTS = ("surface_concentration", "current_lag", "charge_direction_ramp")


@pytest.mark.parametrize("effect", EFFECTS)
def test_loop_names_and_sizes_the_hidden_effect(effect: str) -> None:
    """From the plain 1RC baseline: named first, every parameter within the blind cases'
    tolerance of the truth."""
    pair = battery_pair(seed=11, hidden=(effect,))
    soc, ocv = ocv_table()
    res = run_loop(BatteryProblem(pair.cal, pair.val, soc, ocv, CAPACITY_AH), max_steps=1,
                   intervals=False)
    assert [s.effect for s in res.steps] == [effect]
    step = res.steps[0]
    assert step.rmse_after < 0.5 * step.rmse_before and step.rmse_after < 2.0  # noise: 1.5 mV
    for name, truth in HIDDEN[effect].items():
        assert abs(step.params[name] - truth) <= SIZE_TOLERANCE * truth, (name, step.params)


@pytest.mark.parametrize("effect", EFFECTS)
def test_residual_signature_is_the_effects_regressor(effect: str) -> None:
    """The baseline's residual on a cell with the effect correlates with the effect's own
    regressor among the two strongest of every regressor (partial correlation, given the
    baseline's sensitivities; a surface state also shows in dOCV/dSoC alone, where the OCV is
    steep)."""
    pair = battery_pair(seed=11, hidden=(effect,))
    soc, ocv = ocv_table()
    prob = BatteryProblem(pair.cal, pair.val, soc, ocv, CAPACITY_AH)
    base = prob.fit((), None)
    char = characterise(prob, base, prob.residual(base))
    ranked = sorted(char.correlations, key=lambda k: -abs(char.correlations[k][1]))
    reg = EFFECT_REGRESSOR[effect]
    assert reg in ranked[:2], {k: char.correlations[k] for k in ranked[:3]}
    assert abs(char.correlations[reg][1]) > 0.35


def _pattern_record(params: CellParameters, name: str, levels: list[float],
                    lengths: list[int], n: int, temp_c: float = 25.0) -> CellData:
    """1 s record from full: a repeated C-rate pattern (discharge +) down to SoC ≈ 0.08, the
    voltage from ``params`` (its extensions included) at a held ``temp_c``."""
    q_ah = float(params.capacity_ah(25.0))
    current = np.resize(np.repeat(levels, lengths) * q_ah, n)
    t = np.arange(n, dtype=float)
    temp = np.full(n, temp_c)
    sim = simulate(params, t, current, temp, 1.0)
    return CellData(name, t, current, sim.voltage_v, temp, np.ones(n, dtype=bool))


def _given_file_problem(**ext: Any) -> tuple[BatteryProblem, CellParameters]:
    """CAL and VAL from the pulse-test 2RC file with the hidden extensions, the file itself
    as the loop's given model (start SoC known: full)."""
    params = load_cell_parameters(PARAMS_2RC)
    truth = replace(params, extensions=CellExtensions(**ext))
    cal = _pattern_record(truth, "cal", [1.0, 2.0, 0.0, -0.5, 1.5, 0.0],
                          [120, 40, 60, 30, 60, 40], 4200)
    val = _pattern_record(truth, "val", [1.5, 0.0, 2.5, -0.8, 1.0, 0.0],
                          [90, 50, 30, 20, 120, 30], 4000)
    prob = BatteryProblem(cal, val, None, None, float(params.capacity_ah(25.0)),
                          base_params=params, initial_soc=1.0)
    return prob, params


def test_given_file_surface_state_is_recovered_with_unit_table_scales() -> None:
    kappa_s, tau_s = 150.0, 60.0
    prob, params = _given_file_problem(surface_drop_s=kappa_s, surface_tau_s=tau_s)
    assert [s.name for s in table_scale_specs(params)] == ["r0_scale", "r_rc1_scale",
                                                           "r_rc2_scale"]
    base = prob.fit((), None)
    res0 = prob.residual(base)
    # the file alone sits above the depleted cell (measured − model < 0), most near empty
    assert res0.min() < -0.05 and np.mean(res0[-600:]) < np.mean(res0[:600])
    fit = prob.fit(("surface_concentration",), base)
    assert fit.values["surface_drop_s"] == pytest.approx(kappa_s, rel=0.05)
    assert fit.values["surface_tau_s"] == pytest.approx(tau_s, rel=0.1)
    for spec in table_scale_specs(params):
        assert fit.values[spec.name] == pytest.approx(1.0, abs=0.05), spec.name
    assert float(np.sqrt(np.mean(prob.residual(fit) ** 2))) < 5e-4
    # the loop names it on the given file
    res = run_loop(prob, max_steps=1, intervals=False)
    assert [s.effect for s in res.steps] == ["surface_concentration"]


def test_given_file_surface_activation_is_recovered_from_two_temperatures() -> None:
    """CAL at 25 and 0 °C: the surface state carries its Arrhenius law (``TEMP_LAWS``), and
    κ_s, τ_s (at 25 °C) and E_d/R are recovered; the loop names the effect."""
    kappa_s, tau_s, act_k = 150.0, 40.0, 3000.0
    params = load_cell_parameters(PARAMS_2RC)
    truth = replace(params, extensions=CellExtensions(
        surface_drop_s=kappa_s, surface_tau_s=tau_s, surface_activation_k=act_k))
    pattern = ([1.0, 2.0, 0.0, -0.5, 1.5, 0.0], [120, 40, 60, 30, 60, 40])
    cals = [_pattern_record(truth, f"cal{t:g}", *pattern, 4000, temp_c=t) for t in (25.0, 0.0)]
    vals = [_pattern_record(truth, f"val{t:g}", [1.5, 0.0, 2.5, -0.8, 1.0, 0.0],
                            [90, 50, 30, 20, 120, 30], 3800, temp_c=t) for t in (25.0, 0.0)]
    prob = BatteryProblem(cals, vals, None, None, float(params.capacity_ah(25.0)),
                          base_params=params, initial_soc=1.0)
    assert "surface_activation_k" in {s.name for s in prob.specs(("surface_concentration",))}
    fit = prob.fit(("surface_concentration",), prob.fit((), None))
    assert fit.values["surface_drop_s"] == pytest.approx(kappa_s, rel=0.05)
    assert fit.values["surface_tau_s"] == pytest.approx(tau_s, rel=0.1)
    assert fit.values["surface_activation_k"] == pytest.approx(act_k, rel=0.1)
    ext = fit.params.extensions
    assert ext is not None and ext.surface_activation_k == fit.values["surface_activation_k"]
    res = run_loop(prob, max_steps=1, intervals=False)
    assert [s.effect for s in res.steps] == ["surface_concentration"]
    assert res.steps[0].params["surface_activation_k"] == pytest.approx(act_k, rel=0.1)


def test_given_file_lag_is_recovered_and_named_over_a_second_branch() -> None:
    """On a given file R0 is not refitted, so a lag is not an RC branch of R0 in disguise."""
    prob, _ = _given_file_problem(current_lag_s=0.5)
    base = prob.fit((), None)
    fit = prob.fit(("current_lag",), base)
    assert fit.values["current_lag_s"] == pytest.approx(0.5, rel=0.05)
    res = run_loop(prob, max_steps=1, intervals=False)
    assert [s.effect for s in res.steps] == ["current_lag"]


def test_vocabulary_entries_are_complete() -> None:
    for effect in EFFECTS:
        assert {s.name for s in PARAMS[effect]} == set(HIDDEN[effect])
        assert effect in EFFECT_REGRESSOR
    # the fitted parameter file carries the effect as the cell file's keys
    pair = battery_pair(seed=2, hidden=EFFECTS, duration_s=300.0)
    ext = pair.truth.extensions
    assert ext is not None and ext.has_surface and ext.has_lag and ext.has_charge_ramp


def test_cli_saves_a_file_the_controller_runs(tmp_path: Path) -> None:
    """`diagnose battery --save-params` with the new effect: the file loads and the EKF runs it."""
    from controller.battery.ekf import EkfSettings, SocEkf
    from controller.battery.params import save_cell_parameters

    prob, _ = _given_file_problem(surface_drop_s=150.0, surface_tau_s=60.0)
    fit = prob.fit(("surface_concentration",), prob.fit((), None))
    path = tmp_path / "cell.json"
    save_cell_parameters(fit.params, path)
    cell = load_cell_parameters(path)
    assert cell.extensions is not None and cell.extensions.surface_drop_s == pytest.approx(
        fit.values["surface_drop_s"])
    ekf = SocEkf(cell, EkfSettings(1e-5, 1e-4, 0.003, 0.2, 0.02), 0.5)
    for _ in range(100):
        ekf.step(3.0, 3.5, 25.0, 1.0)
    assert ekf.surface_soc_drop > 0.0
