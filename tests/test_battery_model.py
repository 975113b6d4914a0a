"""Battery ECM: discretisation, tables, scaling, parameter files (controller/battery)."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.battery import (
    CellParameters,
    EcmCell,
    PackConfiguration,
    PackModel,
    Table1D,
    Table2D,
    load_cell_parameters,
    pack_parameters,
    predict_terminal_voltage,
    save_cell_parameters,
    simulate,
    soc_from_ocv,
)
from controller.battery.ecm import first_order_recursion
from controller.battery.params import parameters_to_dict
from controller.errors import DataError
from sim_harness.bench.battery_models import drive_profile
from sim_harness.identify.apriori import build_apriori_parameters

CELLS = Path(__file__).resolve().parents[1] / "config" / "cells"
P50B = CELLS / "molicel_p50b.json"
E50 = CELLS / "samsung_inr21700_50e.json"


def const_table(value: float) -> Table2D:
    return Table2D([0.5], [25.0], [[value]])


def make_params(
    *,
    ocv: Table2D | None = None,
    r0: float = 0.01,
    rc: tuple[tuple[float, float], ...] = ((0.005, 10.0),),
    capacity_ah: float = 5.0,
) -> CellParameters:
    """Synthetic cell: linear OCV 3.0→4.2 V unless given, constant R/τ."""
    return CellParameters(
        name="synthetic",
        chemistry="test",
        n_rc=len(rc),
        capacity_ah=Table1D([25.0], [capacity_ah]),
        ocv_v=ocv if ocv is not None else Table2D([0.0, 1.0], [25.0], [[3.0], [4.2]]),
        r0_ohm=const_table(r0),
        r_rc_ohm=tuple(const_table(r) for r, _ in rc),
        tau_rc_s=tuple(const_table(t) for _, t in rc),
        voltage_min_v=2.5,
        voltage_max_v=4.2,
        max_discharge_current_a=50.0,
        max_charge_current_a=5.0,
        provenance={"source": "unit test", "method": "synthetic"},
    )


# --------------------------------------------------------------------------- discretisation
@pytest.mark.parametrize("rc", [((0.005, 10.0),), ((0.004, 2.0), (0.006, 60.0))])
def test_zoh_matches_analytic_step_response(rc: tuple[tuple[float, float], ...]) -> None:
    """Constant-current step then rest, irregular Δt up to 5 s: exact to rounding (Euler is not)."""
    p = make_params(rc=rc)
    rng = np.random.default_rng(1)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.01, 5.0, 400))])
    t_off = float(t[200])
    current = np.where(t <= t_off, 10.0, 0.0)
    current[0] = 10.0
    res = simulate(p, t, current, np.full(t.size, 25.0), soc0=0.9)

    # analytic: v_j(t) = R_j I (1 − e^(−t/τ_j)) on, then decays; SoC linear while on.
    q_as = 5.0 * 3600.0
    soc = 0.9 - 10.0 * np.minimum(t, t_off) / q_as
    v_rc = np.zeros((len(rc), t.size))
    for k, (r, tau) in enumerate(rc):
        on = r * 10.0 * (1.0 - np.exp(-np.minimum(t, t_off) / tau))
        v_rc[k] = np.where(t <= t_off, on, on * np.exp(-(t - t_off) / tau))
    ocv = 3.0 + 1.2 * soc
    v_expected = ocv - 0.01 * current - v_rc.sum(axis=0)

    np.testing.assert_allclose(res.soc, soc, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res.v_rc_v, v_rc, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res.voltage_v, v_expected, rtol=0, atol=1e-12)
    assert not res.extrapolating.any()

    cell = EcmCell(p, 0.9)
    for k in range(1, t.size):
        cell.step(float(current[k]), 25.0, float(t[k] - t[k - 1]))
        assert cell.terminal_voltage(float(current[k]), 25.0) == pytest.approx(
            v_expected[k], abs=1e-12
        )


def test_forward_euler_would_fail_the_analytic_check() -> None:
    """Guard that the analytic test discriminates: Euler with Δt = 5 s, τ = 10 s is far off."""
    r, tau, i, dt = 0.005, 10.0, 10.0, 5.0
    v_euler = 0.0
    for _ in range(4):
        v_euler += dt * (-v_euler / tau + i * r / tau)
    v_exact = r * i * (1.0 - math.exp(-20.0 / tau))
    assert abs(v_euler - v_exact) > 1e-3


def test_simulate_equals_ecmcell_loop_on_drive_profile() -> None:
    """Vectorised simulate and the runtime EcmCell give the same voltage, SoC, RC and flags."""
    p = load_cell_parameters(E50)
    current, _, time_s = drive_profile(p, 4000, 0.1, seed=3)
    temp = list(np.linspace(-25.0, 45.0, 4000))  # crosses both temperature edges
    res = simulate(p, time_s, current, temp, soc0=0.95, v_rc0=[0.01, -0.02])
    cell = EcmCell(p, 0.95, [0.01, -0.02])
    v0 = cell.terminal_voltage(current[0], temp[0])
    assert v0 == pytest.approx(res.voltage_v[0], abs=1e-12)
    for k in range(1, 4000):
        cell.step(current[k], temp[k], time_s[k] - time_s[k - 1])
        v = cell.terminal_voltage(current[k], temp[k])
        assert v == pytest.approx(res.voltage_v[k], abs=1e-11)
        assert cell.soc == pytest.approx(res.soc[k], abs=1e-13)
        assert cell.extrapolating == bool(res.extrapolating[k])
    assert res.extrapolating[0] and res.extrapolating[-1] and not res.extrapolating[2000]


def test_first_order_recursion_blocks_match_loop() -> None:
    """Block solution of v = e^(−g) v + u equals the loop, including huge g and many blocks."""
    rng = np.random.default_rng(7)
    g = rng.exponential(2.0, 5000)
    g[::97] = 900.0  # beyond the block exponent: decays to ~0 in one step
    g[5] = 0.0
    u = rng.normal(0.0, 1e-3, 5000)
    got = first_order_recursion(g, u, 0.3)
    v = 0.3
    want = np.empty_like(u)
    for k in range(g.size):
        v = math.exp(-g[k]) * v + u[k]
        want[k] = v
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-16)


def test_simulate_is_fast_enough_for_fitting() -> None:
    """10^5 samples well under a second (measured ~0.2–0.3 µs/sample; bound has 30× margin)."""
    p = load_cell_parameters(E50)
    current, temp, time_s = drive_profile(p, 100_000, 0.1, seed=1)
    t, i, tc = np.asarray(time_s), np.asarray(current), np.asarray(temp)
    simulate(p, t, i, tc, 0.9)
    t0 = time.perf_counter()
    simulate(p, t, i, tc, 0.9)
    assert time.perf_counter() - t0 < 1.0


def test_simulate_rejects_bad_input() -> None:
    p = make_params()
    with pytest.raises(ValueError, match="non-decreasing"):
        simulate(p, [0.0, 2.0, 1.0], [0.0, 0.0, 0.0], [25.0] * 3, 0.5)
    with pytest.raises(ValueError, match="equal length"):
        simulate(p, [0.0, 1.0], [0.0], [25.0, 25.0], 0.5)
    with pytest.raises(ValueError, match="n_rc"):
        EcmCell(p, 0.5, [0.0, 0.0])


def test_capacity_depends_on_temperature() -> None:
    """Coulomb counting uses Q(T): the same charge moves SoC twice as far at half capacity."""
    base = make_params()
    p = dataclasses.replace(base, capacity_ah=Table1D([-10.0, 25.0], [2.5, 5.0]))
    cold, warm = EcmCell(p, 0.9), EcmCell(p, 0.9)
    cold.step(5.0, -10.0, 360.0)
    warm.step(5.0, 25.0, 360.0)
    assert 0.9 - cold.soc == pytest.approx(0.2, abs=1e-12)
    assert 0.9 - warm.soc == pytest.approx(0.1, abs=1e-12)


def test_predict_terminal_voltage_closed_form() -> None:
    """Holding I for h equals one exact step of length h (OCV/R0 at the horizon's SoC)."""
    p = load_cell_parameters(E50)
    v_rc = [0.02, 0.01]
    cell = EcmCell(p, 0.6, v_rc)
    cell.step(12.0, 10.0, 30.0)
    expect = cell.terminal_voltage(12.0, 10.0)
    got = predict_terminal_voltage(p, 0.6, v_rc, 12.0, 10.0, 30.0)
    assert got == pytest.approx(expect, abs=1e-12)
    # and it is below the instantaneous voltage (RC charging + SoC drop under discharge)
    assert got < EcmCell(p, 0.6, v_rc).terminal_voltage(12.0, 10.0)


def test_soc_from_ocv_inverts_the_table() -> None:
    p = load_cell_parameters(P50B)
    for soc in (0.0, 0.01, 0.33, 0.5, 0.97, 1.0):
        assert soc_from_ocv(p, p.ocv_v(soc, 25.0), 25.0) == pytest.approx(soc, abs=1e-12)
    assert soc_from_ocv(p, 5.0, 25.0) == 1.0
    assert soc_from_ocv(p, 1.0, 25.0) == 0.0
    flat = make_params(ocv=Table2D([0.0, 0.4, 0.6, 1.0], [25.0], [[3.0], [3.5], [3.5], [4.0]]))
    assert soc_from_ocv(flat, 3.5, 25.0) == pytest.approx(0.4)
    assert soc_from_ocv(flat, 3.75, 25.0) == pytest.approx(0.8)


# --------------------------------------------------------------------------- tables
def test_bilinear_interpolation_and_clamping() -> None:
    t = Table2D([0.0, 0.5, 1.0], [0.0, 20.0], [[1.0, 2.0], [3.0, 5.0], [4.0, 9.0]])
    assert t(0.5, 0.0) == 3.0  # node
    assert t(0.25, 10.0) == pytest.approx(0.25 * 1.0 + 0.25 * 2.0 + 0.25 * 3.0 + 0.25 * 5.0)
    assert t(0.75, 5.0) == pytest.approx(
        0.5 * (0.75 * 3.0 + 0.25 * 5.0) + 0.5 * (0.75 * 4.0 + 0.25 * 9.0)
    )
    assert t.lookup(0.3, 10.0)[1] is False
    assert t.lookup(1.0, 20.0) == (9.0, False)  # the edge itself is not extrapolation
    assert t.lookup(1.2, 10.0) == (pytest.approx(6.5), True)  # clamped in SoC
    assert t.lookup(0.5, -30.0) == (3.0, True)  # clamped in temperature
    assert t.lookup(-0.1, 99.0) == (2.0, True)  # clamped on both axes (corner)


def test_vectorised_evaluate_equals_scalar_path() -> None:
    rng = np.random.default_rng(2)
    t = Table2D([0.0, 0.1, 0.4, 1.0], [-20.0, 0.0, 25.0], rng.uniform(1, 2, (4, 3)))
    soc = rng.uniform(-0.2, 1.2, 500)
    temp = rng.uniform(-40.0, 50.0, 500)
    values = t.evaluate(soc, temp)
    flags = t.extrapolating(soc, temp)
    for k in range(500):
        v, f = t.lookup(float(soc[k]), float(temp[k]))
        assert v == pytest.approx(values[k], rel=1e-15, abs=0)
        assert f == bool(flags[k])
    assert flags.any() and not flags.all()
    for k in range(100):  # fused runtime call == locate/at/slope_at building blocks
        i, ws, j, wt, f = t.locate(float(soc[k]), float(temp[k]))
        v, slope, f2 = t.value_slope(float(soc[k]), float(temp[k]))
        assert (v, slope, f2) == (t.at(i, ws, j, wt), t.slope_at(i, j, wt), f)


@settings(max_examples=200, deadline=None)
@given(
    soc=st.floats(-0.5, 1.5, allow_nan=False),
    temp=st.floats(-60.0, 80.0, allow_nan=False),
    seed=st.integers(0, 1000),
)
def test_bilinear_stays_within_corner_values(soc: float, temp: float, seed: int) -> None:
    """Property: the value lies between the min and max node values of its cell; the flag is set
    exactly when the point is outside the grid."""
    rng = np.random.default_rng(seed)
    soc_grid, temp_grid = [0.0, 0.3, 1.0], [-20.0, 10.0, 40.0]
    t = Table2D(soc_grid, temp_grid, rng.uniform(-1.0, 1.0, (3, 3)))
    v, flag = t.lookup(soc, temp)
    i, _, j, _, _ = t.locate(soc, temp)
    corners = t.values[i : i + 2, j : j + 2]
    assert corners.min() - 1e-12 <= v <= corners.max() + 1e-12
    assert flag == (not (0.0 <= soc <= 1.0 and -20.0 <= temp <= 40.0))


def test_single_temperature_column_means_no_temperature_dependence() -> None:
    t = Table2D([0.0, 1.0], [25.0], [3.0, 4.0])  # 1-D values accepted for one column
    assert t.lookup(0.5, -40.0) == (3.5, False)
    assert t.lookup(0.5, 80.0) == (3.5, False)
    q = Table1D([25.0], [5.0])
    assert q.lookup(-30.0) == (5.0, False)
    q2 = Table1D([0.0, 25.0], [4.0, 5.0])
    assert q2.lookup(12.5) == (4.5, False)
    assert q2.lookup(30.0) == (5.0, True)
    np.testing.assert_array_equal(q2.evaluate_with_flag([-5.0, 10.0])[1], [True, False])


def test_d_dsoc_slopes() -> None:
    t = Table2D([0.0, 0.5, 1.0], [0.0, 20.0], [[1.0, 2.0], [3.0, 5.0], [4.0, 9.0]])
    # inside a segment: matches a finite difference, temperature-weighted
    for soc, temp in [(0.2, 0.0), (0.7, 20.0), (0.3, 10.0), (0.9, 5.0)]:
        h = 1e-6
        fd = (t(soc + h, temp) - t(soc - h, temp)) / (2 * h)
        assert t.d_dsoc(soc, temp) == pytest.approx(fd, rel=1e-6)
    assert t.d_dsoc(0.2, 10.0) == pytest.approx((3.0 - 1.0 + 5.0 - 2.0) / 2 / 0.5)
    # at and beyond the edges: the edge segment's slope (EKF keeps observability)
    assert t.d_dsoc(1.0, 0.0) == pytest.approx(2.0)
    assert t.d_dsoc(1.3, 0.0) == pytest.approx(2.0)
    assert t.d_dsoc(-0.2, 20.0) == pytest.approx(6.0)
    # interior node: right-hand segment
    assert t.d_dsoc(0.5, 0.0) == pytest.approx(2.0)
    assert const_table(1.0).d_dsoc(0.3, 25.0) == 0.0


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([0.0, 0.5, 0.4], [25.0], [[1.0], [2.0], [3.0]]), "strictly increasing"),
        (([0.0, 1.0], [25.0, 0.0], [[1.0, 1.0], [2.0, 2.0]]), "strictly increasing"),
        (([0.0, 1.0], [25.0], [[1.0], [2.0], [3.0]]), "shape"),
        (([0.0, 1.0], [25.0], [[1.0], [float("nan")]]), "finite"),
        (([], [25.0], []), "non-empty"),
    ],
)
def test_table_validation(args: tuple[Any, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Table2D(*args)


# --------------------------------------------------------------------------- pack scaling
def test_pack_144s3p_is_exactly_144x_voltage_and_3x_current() -> None:
    p = load_cell_parameters(P50B)
    config = PackConfiguration(144, 3)
    pack = PackModel(p, config, 0.9)
    cell = EcmCell(p, 0.9)
    current, temp, _ = drive_profile(p, 3000, 0.1, seed=5)
    for k in range(3000):
        pack_current = 3.0 * current[k]
        cell_current = pack_current / 3.0  # what each of the 3 parallel cells carries
        pack.step(pack_current, temp[k], 0.1)
        cell.step(cell_current, temp[k], 0.1)
        assert pack.terminal_voltage(pack_current, temp[k]) == 144.0 * cell.terminal_voltage(
            cell_current, temp[k]
        )
        assert pack.soc == cell.soc
    assert config.cell_current_a(300.0) == 100.0
    assert config.pack_voltage_v(3.7) == pytest.approx(532.8)
    assert config.n_cells == 432


def test_pack_parameters_follow_quilici_2026_eq_6_to_8() -> None:
    """Eq. 6–8 pack-level parameters give the same response as 144 × cell at I/3."""
    p = load_cell_parameters(P50B)
    config = PackConfiguration(144, 3)
    pp = pack_parameters(p, config)
    # Quilici et al. (2026), Table 1: 15 Ah, 360 V minimum
    assert pp.capacity_ah(25.0) == pytest.approx(15.0)
    assert pp.voltage_min_v == pytest.approx(360.0)
    assert pp.nominal_voltage_v == pytest.approx(532.8)
    np.testing.assert_allclose(pp.r0_ohm.values, p.r0_ohm.values * 48.0, rtol=1e-15)
    assert pp.tau_rc_s == p.tau_rc_s
    c1 = p.tau_rc_s[0](0.5, 25.0) / p.r_rc_ohm[0](0.5, 25.0)
    c1_pack = pp.tau_rc_s[0](0.5, 25.0) / pp.r_rc_ohm[0](0.5, 25.0)
    assert c1_pack == pytest.approx(config.pack_capacitance_f(c1), rel=1e-12)
    current, temp, time_s = drive_profile(p, 5000, 0.1, seed=9)
    cell = simulate(p, time_s, current, temp, 0.8)
    pack = simulate(pp, time_s, np.asarray(current) * 3.0, temp, 0.8)
    np.testing.assert_allclose(pack.voltage_v, 144.0 * cell.voltage_v, rtol=1e-12)
    np.testing.assert_allclose(pack.soc, cell.soc, rtol=0, atol=1e-13)
    with pytest.raises(ValueError, match="n_series"):
        PackConfiguration(0, 3)


# --------------------------------------------------------------------------- parameter files
def test_parameter_file_round_trip(tmp_path: Path) -> None:
    for src in (P50B, E50):
        p = load_cell_parameters(src)
        out = tmp_path / src.name
        save_cell_parameters(p, out)
        q = load_cell_parameters(out)
        assert q == p
        assert json.loads(out.read_text())["format_version"] == 1
    # tables with several temperature columns survive too
    p = make_params(rc=((0.003, 5.0), (0.002, 50.0)))
    r0 = Table2D([0.0, 1.0], [-10.0, 25.0], [[0.02, 0.01], [0.03, 0.011]])
    p2 = dataclasses.replace(p, r0_ohm=r0)
    save_cell_parameters(p2, tmp_path / "x.json")
    assert load_cell_parameters(tmp_path / "x.json") == p2


@pytest.mark.parametrize("path", [P50B, E50])
def test_shipped_apriori_files_rebuild_from_their_provenance(path: Path) -> None:
    """Honest provenance: the stored assumptions reproduce every table exactly."""
    p = load_cell_parameters(path)
    prov = dict(p.provenance)
    assert "NOT a fit" in prov["source"]
    assert prov["fit_residuals"] is None
    assumptions = prov.pop("assumptions")
    rebuilt = build_apriori_parameters(assumptions, prov)
    assert rebuilt == p


@pytest.mark.parametrize("path", [P50B, E50])
def test_apriori_current_part_is_the_panasonic_reference_scaled_by_the_r0_ratio(
        path: Path) -> None:
    """b(H) = the stated reference b(H) × r0_ref_ohm / reference R0, at every SoC and temperature;
    without ``resistance_error`` the builder gives no current part (the earlier files)."""
    p = load_cell_parameters(path)
    assumptions = p.provenance["assumptions"]
    spec = assumptions["voltage_margin"]
    ref = spec["resistance_error"]
    term = p.voltage_margin
    assert term is not None and term.kind == "a_priori"
    assert "Current part (resistance_error)" in term.provenance["method"]
    ratio = assumptions["r0_ref_ohm"] / ref["reference_r0_ohm"]
    for h, b_mohm in zip(spec["horizons_s"], ref["reference_mohm"], strict=True):
        for soc, temp in ((0.05, -20.0), (0.5, 25.0), (0.95, 40.0)):
            assert term.resistance_ohm(soc, temp, h) == pytest.approx(1e-3 * b_mohm * ratio)
    b10 = term.resistance_ohm(0.5, 25.0, 10.0)
    assert term.sigma_v(0.5, 25.0, 10.0, 20.0) == pytest.approx(
        term.sigma_v(0.5, 25.0, 10.0) + 20.0 * b10)
    prov = dict(p.provenance)
    bare = copy.deepcopy(prov.pop("assumptions"))
    del bare["voltage_margin"]["resistance_error"]
    earlier = build_apriori_parameters(bare, prov).voltage_margin
    assert earlier is not None and earlier.resistance_error_ohm == ()
    assert earlier.model_error_v == term.model_error_v


def test_apriori_rebuild_command_rewrites_a_file_from_its_assumptions(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sim_harness.identify.apriori import main

    copy_ = tmp_path / P50B.name
    data = json.loads(P50B.read_text())
    data["provenance"]["assumptions"]["voltage_margin"]["resistance_error"]["reference_mohm"] = [
        1.0, 2.0, 3.0]
    copy_.write_text(json.dumps(data))
    assert main([str(copy_)]) == 0
    term = load_cell_parameters(copy_).voltage_margin
    assert term is not None
    assert term.resistance_ohm(0.5, 25.0, 30.0) == pytest.approx(3e-3 * 0.009 / 0.0207)
    capsys.readouterr()
    fitted = tmp_path / "panasonic_18650pf_2rc.json"  # a copy: a broken refusal rewrites it
    fitted.write_bytes((CELLS / fitted.name).read_bytes())
    assert main([str(fitted)]) == 2  # a fitted file: refused, left as it was
    assert fitted.read_bytes() == (CELLS / fitted.name).read_bytes()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no provenance.assumptions" in err[0]
    del data["provenance"]["assumptions"]["voltage_margin"]["resistance_error"]["reference_r0_ohm"]
    copy_.write_text(json.dumps(data))
    assert main([str(copy_)]) == 2  # a key missing: one line naming it
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing key 'reference_r0_ohm'" in err[0]
    data["provenance"]["assumptions"]["voltage_margin"]["resistance_error"]["reference_r0_ohm"] = 0
    copy_.write_text(json.dumps(data))
    assert main([str(copy_)]) == 2  # a zero reference R0: one line, no traceback
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reference_r0_ohm must be > 0" in err[0]


def test_apriori_rebuild_dates_the_file_with_the_rebuild_day(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A rebuild records its own UTC date (ISO, as the shipped files carry it); the rest of the
    provenance and every table are what the assumptions give."""
    import datetime as dt

    from sim_harness.identify.apriori import main

    copy_ = tmp_path / P50B.name
    data = json.loads(P50B.read_text())
    data["provenance"]["date"] = "2000-01-01"
    copy_.write_text(json.dumps(data))
    before = dt.datetime.now(dt.UTC).date().isoformat()
    assert main([str(copy_)]) == 0
    after = dt.datetime.now(dt.UTC).date().isoformat()
    rebuilt = load_cell_parameters(copy_)
    assert rebuilt.provenance["date"] in {before, after}
    assert dt.date.fromisoformat(rebuilt.provenance["date"]).isoformat() == (
        rebuilt.provenance["date"])
    shipped = load_cell_parameters(P50B)
    assert dataclasses.replace(
        rebuilt, provenance={**rebuilt.provenance, "date": shipped.provenance["date"]}) == shipped
    out = capsys.readouterr().out
    assert f"dated {rebuilt.provenance['date']}" in out


def test_apriori_rebuild_writes_nothing_when_one_file_is_bad(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every file is built before any is written: a bad second file leaves the first as it was."""
    from sim_harness.identify.apriori import main

    good = tmp_path / P50B.name
    data = json.loads(P50B.read_text())
    data["provenance"]["date"] = "2000-01-01"
    good.write_text(json.dumps(data))
    bad = tmp_path / "bad.json"
    del data["provenance"]["assumptions"]["capacity_ah"]
    bad.write_text(json.dumps(data))
    text = good.read_text()
    assert main([str(good), str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.json" in err[0] and "missing key 'capacity_ah'" in err[0]
    assert good.read_text() == text


def test_apriori_command_line_help_and_usage_errors(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--help exits 0 and says what is rebuilt from what; no file, a missing file or a file of
    the wrong kind is one line and exit 2, usage and file errors alike prefixed with the
    command's name."""
    from sim_harness.identify.apriori import PROG, main

    with pytest.raises(SystemExit) as help_exit:
        main(["--help"])
    assert help_exit.value.code == 0
    out = capsys.readouterr().out
    assert "provenance.assumptions" in out and "provenance.date" in out
    text = tmp_path / "cell.txt"
    text.write_text("x")
    for argv, expected in (([], "required: CELL_FILE.json"),
                           ([str(tmp_path / "missing.json")], "missing.json: file not found"),
                           ([str(text)], "expected an a-priori cell parameter file ending in"
                                         " .json"),
                           (["--all", str(P50B)], "unrecognized arguments: --all")):
        with pytest.raises(SystemExit) as usage_exit:
            main(argv)
        assert usage_exit.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], (argv, err)
        assert err[0].startswith(f"{PROG}: error: "), err
    not_json = tmp_path / "cell.json"
    not_json.write_text("{")
    assert main([str(not_json)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not valid JSON" in err[0]
    assert err[0].startswith(f"{PROG}: error: "), err

def test_shipped_files_match_seed_facts() -> None:
    p50b = load_cell_parameters(P50B)
    assert (p50b.n_rc, p50b.capacity_ah(25.0), p50b.voltage_min_v) == (1, 5.0, 2.5)
    assert 0.010 <= p50b.r0_ohm(0.5, 25.0) + p50b.r_rc_ohm[0](0.5, 25.0) <= 0.015
    e50 = load_cell_parameters(E50)
    assert (e50.n_rc, e50.capacity_ah(25.0), e50.nominal_voltage_v) == (2, 4.9, 3.6)
    assert (e50.max_discharge_current_a, e50.max_charge_current_a) == (9.8, 4.9)
    for p in (p50b, e50):
        assert p.ocv_v(0.0, 25.0) == pytest.approx(2.5, abs=0.01)
        assert p.ocv_v(1.0, 25.0) == pytest.approx(4.2, abs=0.01)


def _mutate(data: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    d = copy.deepcopy(data)
    node: Any = d
    parts = key.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = parts[-1]
    if value is _DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return d


_DELETE = object()


@pytest.mark.parametrize(
    ("key", "value", "expect"),
    [
        ("r_rc_ohm.0.values.3", [-0.001] * 6, "r_rc_ohm[0].values"),
        ("tau_rc_s.0.values.0", [0.0] * 6, "tau_rc_s[0].values"),
        ("tau_rc_s.0.values.0", [1.0], "tau_rc_s[0]': 'values' rows must have equal length"),
        ("ocv_v.soc_grid.2", 0.01, "ocv_v"),
        ("r0_ohm.values", [[0.01]], "r0_ohm"),
        ("capacity_ah.values", [0.0], "capacity_ah.values"),
        ("r0_ohm.values.7", [0.01, 0.01, 0.0, 0.01, 0.01, 0.01], "r0_ohm.values"),
        ("tau_rc_s", _DELETE, "tau_rc_s"),
        ("format_version", 2, "format_version"),
        ("n_rc", 2, "r_rc_ohm"),
        ("voltage_max_v", 2.0, "voltage_max_v"),
        ("provenance.source", _DELETE, "provenance.source"),
        ("colour", "red", "colour"),
        ("ocv_v.values.4", ["3.4"], "ocv_v"),
        ("ocv_v.values.4", [2.6], "ocv_v.values"),
    ],
)
def test_bad_parameter_file_is_a_one_line_data_error(
    tmp_path: Path, key: str, value: Any, expect: str
) -> None:
    data = parameters_to_dict(load_cell_parameters(P50B))
    bad = tmp_path / "bad_cell.json"
    bad.write_text(json.dumps(_mutate(data, key, value)))
    with pytest.raises(DataError) as info:
        load_cell_parameters(bad)
    msg = str(info.value)
    assert "\n" not in msg
    assert str(bad) in msg
    assert expect in msg


def test_soc_grid_in_percent_is_rejected(tmp_path: Path) -> None:
    data = parameters_to_dict(load_cell_parameters(P50B))
    data["r0_ohm"]["soc_grid"] = [100.0 * s for s in data["r0_ohm"]["soc_grid"]]
    bad = tmp_path / "pct.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(DataError, match=r"key 'r0_ohm.soc_grid'.*percent"):
        load_cell_parameters(bad)


def test_unreadable_or_invalid_json_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="cannot read"):
        load_cell_parameters(tmp_path / "missing.json")
    broken = tmp_path / "broken.json"
    broken.write_text('{"format_version": 1,,}')
    with pytest.raises(DataError, match=r"broken.json: not valid JSON \(line 1"):
        load_cell_parameters(broken)


@pytest.mark.parametrize("path", sorted(CELLS.glob("*.json")), ids=lambda p: p.name)
def test_every_shipped_cell_file_loads_and_round_trips(path: Path, tmp_path: Path) -> None:
    """A format change (e.g. an extension key renamed) must not leave a shipped file unreadable."""
    params = load_cell_parameters(path)
    out = tmp_path / path.name
    save_cell_parameters(params, out)
    again = load_cell_parameters(out)
    assert again.extensions == params.extensions and again.n_rc == params.n_rc
