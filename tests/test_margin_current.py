"""The current-dependent model error σ_model = a + b·|i| of the limits' voltage margin: the term
(file format, interpolation; its malformed keys are in test_limits_margin.py), the solver (a
larger current gets a larger margin, the limit is still the largest current that holds the
bound) and the calibration (the current dependence recovered; overlapping windows counted by
their effective number)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from controller.battery.params import (
    CellParameters,
    load_cell_parameters,
    save_cell_parameters,
)
from controller.battery.tables import Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.limits.battery_limits import BatteryHorizonSolver, margin_v
from sim_harness.validate.limits import FIELDS, RecordWindows
from sim_harness.validate.limits_calibrate import (
    allowed_share,
    autocorrelation_time,
    calibrate,
    wilson_upper,
)
from tests.conftest import REPO

CELLS = REPO / "config" / "cells"
K = 2.0
ALPHA = 1.0 - 0.5 * (1.0 + math.erf(K / math.sqrt(2.0)))


def _flat(v: float) -> Table2D:
    return Table2D([0.0, 1.0], [25.0], [[v], [v]])


def _term(a_v: tuple[float, ...], b_ohm: tuple[float, ...] | None,
          horizons: tuple[float, ...] = (2.0, 30.0)) -> ModelErrorTerm:
    return ModelErrorTerm("a_priori", horizons, tuple(_flat(v) for v in a_v), {"method": "test"},
                          resistance_error_ohm=() if b_ohm is None else tuple(
                              _flat(b) for b in b_ohm))


@pytest.fixture(scope="module")
def plain() -> CellParameters:
    return dataclasses.replace(load_cell_parameters(CELLS / "molicel_p50b.json"),
                               voltage_margin=None)


# ----------------------------------------------------------------------------- the term
def test_sigma_grows_with_the_current_magnitude_and_interpolates_in_horizon() -> None:
    term = _term((0.010, 0.030), (0.002, 0.004))
    assert term.sigma_v(0.5, 25.0, 2.0) == pytest.approx(0.010)  # no current: a alone
    assert term.sigma_v(0.5, 25.0, 2.0, 5.0) == pytest.approx(0.010 + 5.0 * 0.002)
    assert term.sigma_v(0.5, 25.0, 2.0, -5.0) == term.sigma_v(0.5, 25.0, 2.0, 5.0)  # |i|
    # halfway in H: both parts halfway
    assert term.resistance_ohm(0.5, 25.0, 16.0) == pytest.approx(0.003)
    assert term.sigma_v(0.5, 25.0, 16.0, 10.0) == pytest.approx(0.020 + 10.0 * 0.003)
    assert term.sigma_v(0.5, 25.0, 100.0, 1.0) == pytest.approx(0.034)  # clamped beyond 30 s
    assert "+ 2.0 mV/A" in term.describe() and "+ 4.0 mV/A" in term.describe()


def test_a_term_without_the_key_is_written_and_applied_as_before(
        tmp_path: Path, plain: CellParameters) -> None:
    old = _term((0.01, 0.02), None)
    assert "resistance_error_ohm" not in old.to_dict()
    assert old.resistance_ohm(0.3, 25.0, 10.0) == 0.0
    assert old.sigma_v(0.3, 25.0, 10.0, 50.0) == old.sigma_v(0.3, 25.0, 10.0)
    # the shipped a-priori files carry a current part; without it (the earlier layout) a file is
    # written without the key and reads back the same, byte for byte when saved again
    for name in ("molicel_p50b.json", "samsung_inr21700_50e.json"):
        cell = load_cell_parameters(CELLS / name)
        assert cell.voltage_margin is not None and cell.voltage_margin.resistance_error_ohm
        save_cell_parameters(cell, tmp_path / name)
        assert (tmp_path / name).read_bytes() == (CELLS / name).read_bytes()
        earlier = dataclasses.replace(cell, voltage_margin=dataclasses.replace(
            cell.voltage_margin, resistance_error_ohm=()))
        save_cell_parameters(earlier, tmp_path / "earlier.json")
        assert "resistance_error_ohm" not in (tmp_path / "earlier.json").read_text()
        again = load_cell_parameters(tmp_path / "earlier.json")
        assert again == earlier
        save_cell_parameters(again, tmp_path / "again.json")
        assert (tmp_path / "again.json").read_bytes() == (tmp_path / "earlier.json").read_bytes()
    new = dataclasses.replace(plain, voltage_margin=_term((0.01, 0.02), (0.001, 0.002)))
    save_cell_parameters(new, tmp_path / "new.json")
    assert load_cell_parameters(tmp_path / "new.json") == new


# ----------------------------------------------------------------------------- the solver
def _solve(cell: CellParameters, soc: float = 0.3, sigma: float = 0.01, h: float = 10.0
           ) -> float:
    return BatteryHorizonSolver(cell).solve(soc, 25.0, [0.0] * cell.n_rc, h, cell.voltage_min_v,
                                            True, 200.0, K, sigma)[0]


def test_a_larger_current_gets_a_larger_margin_and_the_limit_holds_it_exactly(
        plain: CellParameters) -> None:
    cell = dataclasses.replace(plain, voltage_margin=_term((0.01, 0.01), (0.002, 0.002)))
    solver = BatteryHorizonSolver(cell)
    assert solver.model_sigma_v(0.3, 25.0, 10.0, 40.0) > solver.model_sigma_v(0.3, 25.0, 10.0, 4.0)
    soc, sigma = 0.3, 0.01

    def held(i: float) -> float:
        """min over both points of V − k·σ_V − V_min at cell current i."""
        v0, v1, s0, s1 = solver.prediction(soc, 25.0, [0.0], i, 10.0, K * sigma)
        sm = solver.model_sigma_v(soc, 25.0, 10.0, i)
        return min(v0 - margin_v(s0, K, sm), v1 - margin_v(s1, K, sm)) - cell.voltage_min_v

    limit = _solve(cell, soc, sigma)
    assert 0.0 < limit < 200.0
    assert 0.0 <= held(limit) < 2e-4  # the bound holds at the limit, to the tolerance
    assert held(limit + 0.05) < 0.0  # and a little more current breaks it: the largest current
    currents = np.linspace(0.0, 150.0, 61)
    assert np.all(np.diff([held(float(i)) for i in currents]) < 0.0)  # monotone: bracketed
    # more resistance error, less current; none at all is the current-independent limit
    without = _solve(dataclasses.replace(cell, voltage_margin=_term((0.01, 0.01), None)))
    more = _solve(dataclasses.replace(cell, voltage_margin=_term((0.01, 0.01), (0.004, 0.004))))
    assert more < limit < without


# Compiled = pure with a current part: tests/test_end_of_discharge.py runs the solver on the
# shipped diagnosed file (whose calibrated margin has one, test_limits_margin.py checks that) on
# both builds and compares every result.


# ----------------------------------------------------------------------------- the calibration
def _record(err_v: np.ndarray, current_a: np.ndarray, name: str,
            horizons: tuple[float, ...] = (2.0,),
            spacing_s: float = 2.0) -> RecordWindows:
    n = err_v.size
    w = {f: np.zeros(n) for f in FIELDS}
    w["time_s"] = spacing_s * np.arange(n, dtype=float)
    w["tick"] = np.arange(n, dtype=float)
    w["soc_est"] = np.full(n, 0.6)
    w["temp_c"] = np.full(n, 25.0)
    w["err_v"] = err_v
    w["pred_min_v"] = err_v
    w["current_a"] = current_a
    rec = RecordWindows(name, 25.0, "0" * 64, None)
    rec.horizons = {h: dict(w) for h in horizons}
    return rec


def test_calibration_recovers_a_current_dependent_error() -> None:
    """Independent windows with error (a + b·|i|)·N(0, 1): the fitted a + b·|i| is the true one
    (the margin k·σ then covers Φ(k) of the windows at every current)."""
    rng = np.random.default_rng(5)
    a0, b0 = 0.004, 0.003
    n = 60_000
    current = rng.uniform(0.0, 10.0, n)
    err = (a0 + b0 * current) * rng.standard_normal(n)
    term, rows = calibrate([_record(err, current, "synthetic")], [2.0], K)
    b = term.resistance_ohm(0.6, 25.0, 2.0)
    a = term.sigma_v(0.6, 25.0, 2.0)
    assert b == pytest.approx(b0, rel=0.15)
    for i in (1.0, 5.0, 9.0):
        assert term.sigma_v(0.6, 25.0, 2.0, i) == pytest.approx(a0 + b0 * i, rel=0.12), (a, b)
    # independent windows: the effective sample size is the sample size
    row = next(r for r in rows if r["soc_band"] == [0.5, 0.7])
    assert row["n_effective"] == pytest.approx(n, rel=0.1)
    # and the current-independent errors get no current part
    flat = 0.01 * rng.standard_normal(n)
    term0, _ = calibrate([_record(flat, current, "flat")], [2.0], K)
    assert term0.resistance_ohm(0.6, 25.0, 2.0) * 10.0 < 0.1 * term0.sigma_v(0.6, 25.0, 2.0)


def test_autocorrelated_windows_get_a_wider_margin_than_independent_ones() -> None:
    """The same marginal error, once independent and once an AR(1) with ρ = 0.98 (τ ≈ 99): the
    correlated record has far fewer effective windows and so a more conservative σ_model."""
    rng = np.random.default_rng(7)
    n = 20_000
    white = rng.standard_normal(n)
    rho = 0.98
    ar = np.empty(n)
    ar[0] = white[0]
    for j in range(1, n):
        ar[j] = rho * ar[j - 1] + math.sqrt(1.0 - rho * rho) * white[j]
    zero = np.zeros(n)
    indep, rows_i = calibrate([_record(0.01 * rng.standard_normal(n), zero, "iid")], [2.0], K)
    corr, rows_c = calibrate([_record(0.01 * ar, zero, "ar")], [2.0], K)
    n_i = next(r for r in rows_i if r["soc_band"] == [0.5, 0.7])["n_effective"]
    n_c = next(r for r in rows_c if r["soc_band"] == [0.5, 0.7])["n_effective"]
    assert n_c < n_i / 5.0
    assert corr.sigma_v(0.6, 25.0, 2.0) > indep.sigma_v(0.6, 25.0, 2.0)


def test_overlap_alone_sets_a_floor_on_the_autocorrelation_time() -> None:
    """30 s windows starting every 1 s share their samples: at least 30 windows per effective
    one even where the errors look independent."""
    rng = np.random.default_rng(8)
    n = 6_000
    rec = _record(0.01 * rng.standard_normal(n), np.zeros(n), "iid", horizons=(30.0,),
                  spacing_s=1.0)
    _, rows = calibrate([rec], [30.0], K)
    row = next(r for r in rows if r["soc_band"] == [0.5, 0.7])
    assert row["n_effective"] <= n / 30.0 + 1e-6


def test_ar1_autocorrelation_time_and_the_wilson_bound() -> None:
    rng = np.random.default_rng(9)
    phi = 0.8
    x = np.empty(200_000)
    x[0] = 0.0
    e = rng.standard_normal(x.size)
    for j in range(1, x.size):
        x[j] = phi * x[j - 1] + e[j]
    assert autocorrelation_time([x]) == pytest.approx((1 + phi) / (1 - phi), rel=0.15)
    assert autocorrelation_time([rng.standard_normal(50_000)]) == pytest.approx(1.0, abs=0.1)
    assert autocorrelation_time([np.zeros(100)], floor=4.0) == 4.0
    # Wilson: nothing seen in n trials still bounds the share by about z²/n
    assert wilson_upper(0.0, 100.0) == pytest.approx(1.2816**2 / (100 + 1.2816**2), rel=1e-3)
    assert wilson_upper(0.02, 1e7) == pytest.approx(0.02, rel=5e-3)
    # little evidence: no window may be uncovered; much: close to the nominal share
    assert allowed_share(20.0, ALPHA) == 0.0
    assert 0.9 * ALPHA < allowed_share(1e6, ALPHA) <= ALPHA
    assert wilson_upper(allowed_share(500.0, ALPHA), 500.0) <= ALPHA + 1e-9
