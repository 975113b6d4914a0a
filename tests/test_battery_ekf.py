"""SoC EKF: equality with filterpy, NIS consistency, convergence, skipped measurements."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from controller.battery import (
    CellParameters,
    EcmCell,
    EkfSettings,
    SocEkf,
    load_cell_parameters,
    simulate,
)
from controller.battery.ekf import measurement_tables, open_loop_branches
from sim_harness.bench.battery_models import bench_ekf_step, drive_profile
from sim_harness.validate.filterpy_reference import FilterpySocEkf

CELLS = Path(__file__).resolve().parents[1] / "config" / "cells"
P50B = CELLS / "molicel_p50b.json"
E50 = CELLS / "samsung_inr21700_50e.json"
#: 3 RC branches, the third a slow-diffusion branch (τ 10⁴ s) that the EKF runs open loop
DIAGNOSED = CELLS / "panasonic_18650pf_diagnosed.json"

SETTINGS = EkfSettings(
    soc_process_noise=1e-5,
    rc_process_noise_v=1e-4,
    voltage_noise_v=0.005,
    initial_soc_sigma=0.2,
    initial_rc_sigma_v=0.01,
)


def measured_record(
    params: CellParameters, n: int, dt_s: float, soc0: float, noise_v: float, seed: int
) -> tuple[list[float], list[float], list[float]]:
    """Drive-like current, temperature and noisy terminal voltage from the exact model."""
    current, temp, time_s = drive_profile(params, n, dt_s, seed=seed)
    res = simulate(params, time_s, current, temp, soc0)
    rng = np.random.default_rng(seed + 100)
    voltage = [float(v) for v in res.voltage_v + rng.normal(0.0, noise_v, n)]
    return current, temp, voltage


#: R follows the cell file's model-error term (all three cell files below carry one)
RECOVERY = dataclasses.replace(SETTINGS, model_error_noise_scale=2.0)


#: the model error as a Gauss–Markov bias state (τ_b 30 s); and with the slow branch's voltage
#: unknown at the start (a consider state, 30 mV)
BIAS = dataclasses.replace(SETTINGS, model_error_bias_tau_s=30.0)
BIAS_SLOW = dataclasses.replace(BIAS, initial_slow_sigma_v=0.03)
#: one voltage sample fused per second (of ten)
DECIMATED = dataclasses.replace(BIAS_SLOW, measurement_interval_s=1.0)


@pytest.mark.parametrize("settings", [SETTINGS, RECOVERY, BIAS, BIAS_SLOW, DECIMATED],
                         ids=["plain", "recovery", "bias", "bias-slow", "decimated"])
@pytest.mark.parametrize("path", [P50B, E50, DIAGNOSED])
def test_ekf_matches_filterpy_to_1e9(path: Path, settings: EkfSettings) -> None:
    """Same model, noises and inputs: state, covariance and NIS agree with filterpy each step."""
    p = load_cell_parameters(path)
    assert p.voltage_margin is not None
    if not any(open_loop_branches(p)):  # no slow branch: the consider σ has nothing to act on
        settings = dataclasses.replace(settings, initial_slow_sigma_v=0.0)
    n, dt = 3000, 0.1
    current, temp, voltage = measured_record(p, n, dt, soc0=0.7, noise_v=0.005, seed=11)
    ours = SocEkf(p, settings, 0.85)  # 15 points off: large corrections early on
    ref = FilterpySocEkf(p, settings, 0.85)
    worst = 0.0
    for k in range(n):
        valid = not (1000 <= k < 1100)  # a stretch of invalid measurements (e.g. 0 V DC link)
        ours.step(current[k], voltage[k], temp[k], dt, voltage_valid=valid)
        ref.step(current[k], voltage[k], temp[k], dt, voltage_valid=valid)
        worst = max(
            worst,
            abs(ours.soc - ref.soc),
            max(abs(a - b) for a, b in zip(ours.v_rc_v, ref.v_rc_v, strict=True)),
            float(np.max(np.abs(np.asarray(ours.p) - ref.covariance[:p.n_rc + 1, :p.n_rc + 1]))),
            abs(ours.bias_v - ref.bias_v),
        )
        if settings.model_error_bias_tau_s > 0.0:
            cov_b = ref.covariance[-1, :]
            assert np.max(np.abs(np.asarray(ours.bias_covariance) - cov_b)) < 1e-9
        # fused: every valid sample, or with decimation one per interval
        assert math.isnan(ours.nis) == math.isnan(ref.nis)
        assert math.isnan(ours.nis) == (not valid or (settings.measurement_interval_s > 0.0
                                                      and k % 10 != 0))
        if not math.isnan(ours.nis):
            assert ours.nis == pytest.approx(ref.nis, rel=1e-9, abs=1e-9)
    assert worst < 1e-9
    assert abs(ours.soc - 0.7) < 0.2  # it did move towards the truth (not a frozen filter)


def test_slow_branch_runs_open_loop() -> None:
    """A branch with τ ≥ SLOW_BRANCH_TAU_S gets no Kalman gain: it equals the open-loop model's
    branch voltage, whatever the SoC error, and its covariance stays zero."""
    p = load_cell_parameters(DIAGNOSED)
    assert open_loop_branches(p) == (False, False, True)
    n, dt = 3000, 0.1
    current, temp, voltage = measured_record(p, n, dt, soc0=0.7, noise_v=0.005, seed=3)
    ekf = SocEkf(p, SETTINGS, 0.9)
    cell = EcmCell(p, 0.7)
    for k in range(n):
        ekf.step(current[k], voltage[k], temp[k], dt)
        cell.step(current[k], temp[k], dt)
    assert ekf.v_rc_v[2] == pytest.approx(cell.v_rc_v[2], rel=1e-9, abs=1e-12)
    assert abs(cell.v_rc_v[2]) > 1e-4  # the branch did charge
    cov = np.asarray(ekf.p)
    assert np.all(cov[3, :] == 0.0) and np.all(cov[:, 3] == 0.0)
    assert abs(ekf.soc - 0.7) < 0.15  # the fast states and SoC are still fused


def _consistency_run(
    p: CellParameters, filter_noise_v: float, n: int = 3000, dt: float = 0.5
) -> float:
    """Mean NIS on synthetic data whose process and measurement noise match SETTINGS_NIS."""
    truth = SETTINGS_NIS
    rng = np.random.default_rng(2024)
    current, temp, _ = drive_profile(p, n, dt, seed=21)
    soc_est0 = 0.85
    soc_true0 = soc_est0 + truth.initial_soc_sigma * rng.normal()
    v_rc0 = [truth.initial_rc_sigma_v * rng.normal() for _ in range(p.n_rc)]
    cell = EcmCell(p, soc_true0, v_rc0)
    settings = EkfSettings(
        truth.soc_process_noise,
        truth.rc_process_noise_v,
        filter_noise_v,
        truth.initial_soc_sigma,
        truth.initial_rc_sigma_v,
    )
    ekf = SocEkf(p, settings, soc_est0)
    sq = math.sqrt(dt)
    nis = []
    for k in range(n):
        cell.step(current[k], temp[k], dt)
        cell.soc += truth.soc_process_noise * sq * rng.normal()
        for j in range(p.n_rc):
            cell.v_rc_v[j] += truth.rc_process_noise_v * sq * rng.normal()
        z = cell.terminal_voltage(current[k], temp[k]) + truth.voltage_noise_v * rng.normal()
        ekf.step(current[k], z, temp[k], dt)
        nis.append(ekf.nis)
    return float(np.mean(nis))


SETTINGS_NIS = EkfSettings(
    soc_process_noise=2e-5,
    rc_process_noise_v=2e-4,
    voltage_noise_v=0.003,
    initial_soc_sigma=0.01,
    initial_rc_sigma_v=0.005,
)


@pytest.mark.parametrize("path", [P50B, E50])
def test_nis_is_chi_square_consistent_on_synthetic_data(path: Path) -> None:
    """Mean NIS over N steps lies in the 95 % two-sided chi-square(N)/N interval; a filter told
    the wrong measurement noise (×2 or ×0.5) falls outside it, so the check discriminates."""
    p = load_cell_parameters(path)
    n = 3000
    lo, hi = chi2.ppf(0.025, n) / n, chi2.ppf(0.975, n) / n
    mean_nis = _consistency_run(p, SETTINGS_NIS.voltage_noise_v, n)
    assert lo < mean_nis < hi, (lo, mean_nis, hi)
    assert _consistency_run(p, 2.0 * SETTINGS_NIS.voltage_noise_v, n) < lo
    assert _consistency_run(p, 0.5 * SETTINGS_NIS.voltage_noise_v, n) > hi


@pytest.mark.parametrize("path", [P50B, E50])
@pytest.mark.parametrize("offset", [0.2, -0.2])
def test_soc_converges_from_20_points_started_mid_record(path: Path, offset: float) -> None:
    """Started under load 20 points off: |error| < 2 points within 120 s and stays there."""
    p = load_cell_parameters(path)
    n, dt = 12000, 0.1
    current, temp, voltage = measured_record(p, n, dt, soc0=0.95, noise_v=0.005, seed=4)
    truth = simulate(p, [k * dt for k in range(n)], current, temp, 0.95).soc
    start = 4000  # 400 s in, mid-drive
    assert abs(current[start]) > 0.0 or abs(current[start + 1]) > 0.0
    ekf = SocEkf(p, SETTINGS, float(truth[start - 1]) + offset)
    assert abs(ekf.soc - truth[start - 1]) == pytest.approx(0.2)  # really starts 20 points off
    err = []
    for k in range(start, n):
        ekf.step(current[k], voltage[k], temp[k], dt)
        err.append(abs(ekf.soc - truth[k]))
    settled = int(120.0 / dt)
    assert max(err[settled:]) < 0.02, max(err[settled:])
    assert ekf.soc_sigma < 0.02


def test_invalid_measurements_are_skipped_predict_only() -> None:
    p = load_cell_parameters(E50)
    n, dt = 2000, 0.1
    current, temp, voltage = measured_record(p, n, dt, soc0=0.8, noise_v=0.005, seed=8)
    a = SocEkf(p, SETTINGS, 0.6)
    b = SocEkf(p, SETTINGS, 0.6)
    cell = EcmCell(p, 0.6)
    p00 = a.p[0][0]
    for k in range(n):
        a.step(current[k], voltage[k], temp[k], dt, voltage_valid=False)
        b.step(current[k], 0.0, temp[k], dt, voltage_valid=False)  # garbage, flagged invalid
        cell.step(current[k], temp[k], dt)
        assert math.isnan(a.nis) and math.isnan(a.innovation_v)
    assert a.x == b.x and a.p == b.p
    assert a.soc == pytest.approx(cell.soc, abs=1e-12)  # pure coulomb count
    for got, want in zip(a.v_rc_v, cell.v_rc_v, strict=True):
        assert got == pytest.approx(want, abs=1e-12)
    assert a.p[0][0] == pytest.approx(p00 + n * dt * SETTINGS.soc_process_noise**2, rel=1e-9)
    assert (a.n_updates, a.n_skipped) == (0, n)
    a.step(current[0], voltage[0], temp[0], dt)  # the next valid sample is fused
    assert math.isfinite(a.nis) and a.n_updates == 1 and a.soc != b.soc


def test_non_finite_inputs_never_poison_the_state() -> None:
    p = load_cell_parameters(P50B)
    ekf = SocEkf(p, SETTINGS, 0.7)
    ekf.step(5.0, 3.8, 25.0, 0.1)
    x, cov = list(ekf.x), [list(r) for r in ekf.p]
    for args in [(math.nan, 3.8, 25.0, 0.1), (5.0, 3.8, math.inf, 0.1), (5.0, 3.8, 25.0, -1.0)]:
        ekf.step(*args)
        assert ekf.x == x and ekf.p == cov and math.isnan(ekf.nis)
    assert ekf.n_rejected == 3
    ekf.step(5.0, math.nan, 25.0, 0.1)  # NaN voltage: predict only
    assert ekf.n_skipped == 1 and all(math.isfinite(v) for v in ekf.x)


def test_nis_flags_a_voltage_fault() -> None:
    """A 100 mV sensor offset makes NIS jump far above its chi-square(1) 99.9 % point."""
    p = load_cell_parameters(P50B)
    n, dt = 3000, 0.1
    current, temp, voltage = measured_record(p, n, dt, soc0=0.8, noise_v=0.003, seed=2)
    ekf = SocEkf(p, SETTINGS, 0.8)
    for k in range(2000):
        ekf.step(current[k], voltage[k], temp[k], dt)
    ekf.step(current[2000], voltage[2000] + 0.1, temp[2000], dt)
    assert ekf.nis > chi2.ppf(0.999, 1)
    assert abs(ekf.innovation_v) > 0.05
    assert ekf.ocv_v == pytest.approx(p.ocv_v(ekf.soc, temp[2000]))


def test_measurement_model_extends_ocv_linearly_beyond_the_soc_grid() -> None:
    """Outside 0..1 the EKF's OCV continues with the edge slope (consistent with its Jacobian)
    and R0 stays clamped with zero slope; inside it is the plain table."""
    p = load_cell_parameters(E50)
    ocv_t, r0_t = p.ocv_v, p.r0_ohm
    for soc, edge in [(-0.05, 0.0), (1.07, 1.0)]:
        ocv, docv, r0, dr0, flag = measurement_tables(ocv_t, r0_t, soc, 10.0)
        assert flag and dr0 == 0.0
        assert docv == pytest.approx(ocv_t.d_dsoc(edge, 10.0)) and docv > 0.0
        assert ocv == pytest.approx(ocv_t(edge, 10.0) + docv * (soc - edge))
        assert r0 == r0_t(edge, 10.0)
    ocv, docv, r0, dr0, flag = measurement_tables(ocv_t, r0_t, 0.43, 10.0)
    assert not flag
    assert (ocv, docv, r0, dr0) == (
        ocv_t(0.43, 10.0),
        ocv_t.d_dsoc(0.43, 10.0),
        r0_t(0.43, 10.0),
        r0_t.d_dsoc(0.43, 10.0),
    )


def test_settings_validation() -> None:
    with pytest.raises(ValueError, match="voltage_noise_v"):
        EkfSettings(1e-5, 1e-4, 0.0, 0.1, 0.01)
    with pytest.raises(ValueError, match="soc_process_noise"):
        EkfSettings(-1.0, 1e-4, 0.005, 0.1, 0.01)


def test_bench_ekf_step_reports_both_filters() -> None:
    out = bench_ekf_step(300)
    for key in ("socekf_median_us", "socekf_p99_us", "filterpy_median_us", "filterpy_p99_us"):
        assert out[key] > 0.0
    assert out["max_soc_difference"] < 1e-9


def test_slow_branch_threshold_comes_from_the_settings() -> None:
    """``slow_branch_tau_s`` (config ``ekf.slow_branch_tau_s``) decides which branches run open
    loop; it must be > 0."""
    import dataclasses

    p = load_cell_parameters(DIAGNOSED)
    assert open_loop_branches(p, 1e5) == (False, False, False)
    low = dataclasses.replace(SETTINGS, slow_branch_tau_s=1e5)
    ekf = SocEkf(p, low, 0.7)
    ekf.step(1.0, 3.6, 25.0, 0.1)
    assert np.asarray(ekf.p)[3, 3] > 0.0  # estimated like the fast branches now
    with pytest.raises(ValueError, match="slow_branch_tau_s"):
        dataclasses.replace(SETTINGS, slow_branch_tau_s=0.0)


@pytest.mark.parametrize("name", ["panasonic_18650pf_1rc.json", "panasonic_18650pf_2rc.json"])
def test_unrolled_filter_with_the_charge_transfer_law_matches_filterpy(name: str) -> None:
    """A 1–2 RC file with the law stays on the unrolled path and still equals filterpy (which
    drives the same branch currents through B·u) to 1e-9 each step."""
    import dataclasses

    from controller.battery.extensions import CellExtensions

    base = load_cell_parameters(CELLS / name)
    law = CellExtensions(ct_voltage_v=0.4, ct_rc_branches=base.n_rc)
    p = dataclasses.replace(base, extensions=law)
    n, dt = 3000, 0.1
    current, temp, voltage = measured_record(p, n, dt, soc0=0.7, noise_v=0.005, seed=5)
    ours = SocEkf(p, SETTINGS, 0.85)
    assert not ours._generic  # the unrolled path
    ref = FilterpySocEkf(p, SETTINGS, 0.85)
    plain = SocEkf(base, SETTINGS, 0.85)
    worst = moved = 0.0
    for k in range(n):
        valid = not (1000 <= k < 1100)
        ours.step(current[k], voltage[k], temp[k], dt, voltage_valid=valid)
        ref.step(current[k], voltage[k], temp[k], dt, voltage_valid=valid)
        plain.step(current[k], voltage[k], temp[k], dt, voltage_valid=valid)
        worst = max(worst, abs(ours.soc - ref.soc),
                    max(abs(a - b) for a, b in zip(ours.v_rc_v, ref.v_rc_v, strict=True)),
                    float(np.max(np.abs(np.asarray(ours.p) - ref.covariance))))
        moved = max(moved, max(abs(a - b) for a, b in zip(ours.v_rc_v, plain.v_rc_v,
                                                          strict=True)))
    assert worst < 1e-9
    assert moved > 1e-3  # the law changed the branch voltages (it was not a no-op)
