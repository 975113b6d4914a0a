"""The limits' voltage margin k·σ_V: the SoC σ counted once and with the right sign, the model
error term, its file format, and that an uncertain, stale or implausible input never raises a
limit."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.battery.params import (
    CellParameters,
    load_cell_parameters,
    parameters_to_dict,
    save_cell_parameters,
)
from controller.battery.tables import Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.config.settings import Settings
from controller.errors import DataError
from controller.limits.battery_limits import BatteryHorizonSolver, margin_v
from controller.limits.calculator import MotorInputs, PackInputs, PredictiveLimitCalculator
from controller.limits.reasons import Reason
from sim_harness.validate.limits_calibrate import model_sigma_for_coverage
from tests.conftest import REPO

CELLS = REPO / "config" / "cells"
K = 2.0


@pytest.fixture(scope="module")
def plain() -> CellParameters:
    """The Molicel file without any model-error term (the SoC term alone)."""
    return dataclasses.replace(
        load_cell_parameters(CELLS / "molicel_p50b.json"), voltage_margin=None
    )


def _term(values_v: tuple[float, ...], horizons: tuple[float, ...],
          resistance_ohm: tuple[float, ...] = ()) -> ModelErrorTerm:
    flat = lambda v: Table2D([0.0, 1.0], [25.0], [[v], [v]])  # noqa: E731
    return ModelErrorTerm("a_priori", horizons, tuple(flat(v) for v in values_v),
                          {"method": "test"}, tuple(flat(b) for b in resistance_ohm))


def _solve(cell: CellParameters, soc: float, k: float, sigma: float, discharge: bool = True,
           h: float = 10.0) -> float:
    bound = cell.voltage_min_v if discharge else cell.voltage_max_v
    cap = 200.0
    return BatteryHorizonSolver(cell).solve(soc, 25.0, [0.0] * cell.n_rc, h, bound, discharge,
                                            cap, k, sigma)[0]


@pytest.fixture(scope="module")
def flat_r(plain: CellParameters) -> CellParameters:
    """The Molicel OCV with SoC-independent R and τ: the SoC enters through the OCV alone."""
    const = lambda v: Table2D([0.0, 1.0], [25.0], [[v], [v]])  # noqa: E731
    return dataclasses.replace(plain, r0_ohm=const(0.012), r_rc_ohm=(const(0.006),),
                               tau_rc_s=(const(15.0),))


@pytest.mark.parametrize("soc", [0.12, 0.2, 0.35])
def test_soc_sigma_enters_once_and_lowers_the_discharge_limit(flat_r: CellParameters,
                                                               soc: float) -> None:
    sigma = 0.02
    no_margin = _solve(flat_r, soc, 0.0, 0.0)
    margin = _solve(flat_r, soc, K, sigma)
    old_shift = _solve(flat_r, soc - K * sigma, 0.0, 0.0)  # the former SoC − k·σ solve
    twice = _solve(flat_r, soc - K * sigma, K, sigma)  # shift AND margin: σ counted twice
    assert margin < no_margin - 0.5  # the sign: uncertainty costs current
    # With R, τ independent of SoC the margin IS the former shift: the SoC term, once.
    assert margin == pytest.approx(old_shift, abs=0.01)
    assert twice < margin - 0.5  # counting it twice would cost clearly more
    # At the root the bound holds exactly with the OCV shift computed from the table itself.
    solver = BatteryHorizonSolver(flat_r)
    v_start, v_end, _, _ = solver.prediction(soc, 25.0, [0.0], margin, 10.0, K * sigma)
    soc_end = soc - margin * 10.0 / (3600.0 * flat_r.capacity_ah(25.0))
    shift_end = flat_r.ocv_v(soc_end, 25.0) - flat_r.ocv_v(soc_end - K * sigma, 25.0)
    shift_start = flat_r.ocv_v(soc, 25.0) - flat_r.ocv_v(soc - K * sigma, 25.0)
    worst = min(v_end - shift_end, v_start - shift_start)
    assert 0.0 <= worst - flat_r.voltage_min_v < 2e-4


def test_charge_margin_is_added_towards_v_max(plain: CellParameters) -> None:
    soc, sigma = 0.97, 0.02
    no_margin = _solve(plain, soc, 0.0, 0.0, discharge=False)
    margin = _solve(plain, soc, K, sigma, discharge=False)
    assert margin < no_margin
    solver = BatteryHorizonSolver(plain)
    _, v_end, _, shift_end = solver.prediction(soc, 25.0, [0.0], -margin, 10.0, -K * sigma)
    assert shift_end < 0.0  # SoC k·σ higher: a higher OCV
    assert v_end + abs(shift_end) <= plain.voltage_max_v + 1e-4


def test_model_error_term_is_held_in_quadrature(plain: CellParameters) -> None:
    cell = dataclasses.replace(plain, voltage_margin=_term((0.03, 0.03), (2.0, 30.0)))
    soc = 0.3
    # σ_soc = 0: the margin is k·σ_model alone, so the limit is the plain one against V_min + 60 mV.
    with_term = _solve(cell, soc, K, 0.0)
    raised_bound = BatteryHorizonSolver(plain).solve(
        soc, 25.0, [0.0], 10.0, plain.voltage_min_v + K * 0.03, True, 200.0
    )[0]
    assert with_term == pytest.approx(raised_bound, abs=2e-3)
    # Both terms: less than their sum (quadrature), more than either alone.
    sigma = 0.02
    both = _solve(cell, soc, K, sigma)
    assert both < min(with_term, _solve(plain, soc, K, sigma))
    assert margin_v(0.03, K, 0.04) == pytest.approx(math.hypot(0.03, 0.08))


def test_model_error_interpolates_in_horizon_and_clamps() -> None:
    term = _term((0.010, 0.040), (2.0, 30.0))
    assert term.sigma_v(0.5, 25.0, 16.0) == pytest.approx(0.025)
    assert term.sigma_v(0.5, 25.0, 1.0) == pytest.approx(0.010)
    assert term.sigma_v(0.5, 25.0, 60.0) == pytest.approx(0.040)


def test_old_schema_files_load_and_the_term_round_trips(tmp_path: Path,
                                                        plain: CellParameters) -> None:
    raw = json.loads((CELLS / "molicel_p50b.json").read_text())
    raw.pop("voltage_margin", None)
    old = tmp_path / "old.json"
    old.write_text(json.dumps(raw))
    assert load_cell_parameters(old).voltage_margin is None
    cell = dataclasses.replace(plain, voltage_margin=_term((0.01, 0.02), (2.0, 30.0)))
    save_cell_parameters(cell, tmp_path / "new.json")
    assert load_cell_parameters(tmp_path / "new.json") == cell


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (lambda m: m.update(kind="guess"), "kind must be one of"),
        (lambda m: m.pop("provenance"), "missing key 'provenance'"),
        (lambda m: m["model_error_v"][0].update(values=[[-0.01], [0.01]]), ">= 0 V"),
        (lambda m: m.update(horizons_s=[10.0, 2.0]), "increasing positive"),
        (lambda m: m["model_error_v"].pop(), "one table per horizon"),
        (lambda m: m["resistance_error_ohm"].pop(), "resistance_error_ohm needs one table per"),
        (lambda m: m["resistance_error_ohm"][1].update(values=[[-0.001], [0.0]]), ">= 0 ohm"),
        (lambda m: m.update(resistance_error_ohm=0.002), "resistance_error_ohm must be a list"),
        (lambda m: m["resistance_error_ohm"][0].pop("values"), "resistance_error_ohm[0]"),
        (lambda m: m.update(resistance_error=[]), "unknown key 'resistance_error'"),
    ],
)
def test_bad_margin_term_is_a_one_line_error(
    tmp_path: Path, plain: CellParameters, change: Callable[[dict[str, Any]], object],
    expected: str,
) -> None:
    data = parameters_to_dict(dataclasses.replace(
        plain, voltage_margin=_term((0.01, 0.02), (2.0, 30.0), (0.001, 0.002))
    ))
    change(data["voltage_margin"])
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(DataError) as err:
        load_cell_parameters(path)
    message = str(err.value)
    assert "voltage_margin" in message and expected in message and "\n" not in message


def test_calibration_does_not_count_the_soc_term_again() -> None:
    """Errors σ = √2·10 mV of which the SoC term explains k·10 mV: σ_model = 10 mV, not 14."""
    rng = np.random.default_rng(3)
    err = rng.normal(0.0, math.sqrt(2.0) * 0.010, 200_000)
    target = 0.5 * (1.0 + math.erf(K / math.sqrt(2.0)))
    alone = model_sigma_for_coverage(err, np.zeros_like(err), K, target)
    assert alone == pytest.approx(math.sqrt(2.0) * 0.010, rel=0.03)
    shared = model_sigma_for_coverage(err, np.full_like(err, K * 0.010), K, target)
    assert shared == pytest.approx(0.010, rel=0.05)
    # errors on the safe side (measured above the model) need no model term
    assert model_sigma_for_coverage(-np.abs(err), np.zeros_like(err), K, target) == 0.0


class _Motor:
    def max_constant_current_a(self, horizon_s: float, t_max_c: float) -> float:
        return 500.0


def _limits(settings_: Settings, cell: CellParameters, **kw: object) -> tuple[float, float]:
    pack = PackInputs(fault=Reason.NONE, soc=0.5, soc_sigma=0.01, v_rc_v=[0.0] * cell.n_rc,
                      model_temp_c=25.0, cell_temp_max_c=25.0, cell_temp_min_c=25.0)
    for key, value in kw.items():
        setattr(pack, key, value)
    calc = PredictiveLimitCalculator(settings_, cell)
    out = calc.compute(pack, [MotorInputs(_Motor(), Reason.NONE)] * 2, 1e6, True)
    return out.discharge_current_a, out.charge_current_a


@settings(max_examples=60, deadline=None)
@given(soc=st.floats(0.0, 1.0), sigma=st.floats(0.0, 0.2), temp=st.floats(-20.0, 50.0),
       v_rc=st.floats(-0.05, 0.1), grow=st.floats(1.0, 5.0))
def test_uncertain_stale_or_implausible_input_never_raises_a_limit(
    et17_settings: Settings, soc: float, sigma: float, temp: float, v_rc: float, grow: float
) -> None:
    cell = load_cell_parameters(CELLS / "molicel_p50b.json")
    state = {"soc": soc, "model_temp_c": temp, "v_rc_v": [v_rc] * cell.n_rc}
    dis, chg = _limits(et17_settings, cell, soc_sigma=sigma, **state)
    wider = _limits(et17_settings, cell, soc_sigma=sigma * grow, **state)
    unknown = _limits(et17_settings, cell, soc_sigma=math.nan, **state)
    assert wider[0] <= dis + 1e-6 and wider[1] <= chg + 1e-6
    assert unknown[0] <= dis + 1e-6 and unknown[1] <= chg + 1e-6
    lim = et17_settings.limits
    for fault in (Reason.STALE_BMS_PACKSTATE, Reason.IMPLAUSIBLE_INPUT):
        stale = _limits(et17_settings, cell, soc_sigma=sigma, fault=fault, **state)
        assert stale == (lim.safe_discharge_current_a, lim.safe_charge_current_a)
        assert stale[0] <= dis + 1e-6 and stale[1] <= chg + 1e-6
    nan_soc = _limits(et17_settings, cell, soc_sigma=sigma, **{**state, "soc": math.nan})
    assert nan_soc[0] <= dis + 1e-6 and nan_soc[1] <= chg + 1e-6


@pytest.mark.parametrize("config", ["et17.toml", "two_wheeler.toml"])
def test_check_config_shows_the_a_priori_margin(config: str) -> None:
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "controller.cli", "check-config",
                          str(REPO / "config" / config)], capture_output=True, text=True,
                         cwd=REPO, timeout=300)
    assert res.returncode == 0, res.stderr
    line = res.stdout.strip().splitlines()[-1]
    assert line.startswith("voltage margin: k = 2 x sigma_V")
    assert "A PRIORI (no measured data for this cell)" in line
    # the a-priori current part b = the Panasonic reference × this cell's R0 ratio, shown per A
    b_mohm = {"et17.toml": 13.7 * 9.0 / 20.7, "two_wheeler.toml": 13.7 * 22.0 / 20.7}[config]
    assert f"10 s 20-120 mV + {b_mohm:.1f} mV/A" in line


def test_shipped_panasonic_margin_is_calibrated_with_relative_provenance() -> None:
    cell = load_cell_parameters(CELLS / "panasonic_18650pf_diagnosed.json")
    term = cell.voltage_margin
    assert term is not None and term.kind == "calibrated"
    records = term.provenance["calibration_records"]
    assert len(records) == 10
    assert all(r["name"].startswith("panasonic-18650pf/") and len(r["sha256"]) == 64
               for r in records)
    # the split's fitting records (Cycle_1 and Cycle_2 at every ambient) and nothing else
    assert all("_Cycle_1_" in r["name"] or "_Cycle_2_" in r["name"] for r in records)
    # the current-dependent part and the confidence of the honest calibration are stated
    assert len(term.resistance_error_ohm) == len(term.horizons_s)
    assert term.provenance["confidence"] == 0.9
    assert "effective sample size" in term.provenance["method"]
