"""SoC EKF with coloured model error (``model_error_bias_tau_s``: a Gauss–Markov voltage bias
state) and the open-loop branches as consider states (``initial_slow_sigma_v``)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.battery import CellParameters, EcmCell, EkfSettings, SocEkf, load_cell_parameters
from controller.battery.ecm import simulate
from controller.battery.tables import Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.errors import DataError
from sim_harness.bench.battery_models import drive_profile
from sim_harness.validate import metrics
from tests.both_builds import stdout_of_both_builds
from tests.test_battery_ekf import DIAGNOSED, P50B
from tests.test_battery_ekf import SETTINGS as OLD

BIAS_SIGMA_V = 0.02
BIAS_TAU_S = 30.0
BIAS = dataclasses.replace(OLD, model_error_bias_tau_s=BIAS_TAU_S)
N, DT = 6000, 0.5


def _cell_with_model_error(path: Path, sigma_v: float) -> CellParameters:
    """The cell file with a model-error term of ``sigma_v`` everywhere (one temperature)."""
    p = load_cell_parameters(path)
    table = Table2D([0.0, 1.0], [25.0], [[sigma_v], [sigma_v]])
    term = ModelErrorTerm("calibrated", (2.0,), (table,), {"method": "synthetic (test)"})
    return dataclasses.replace(p, voltage_margin=term)


def _gauss_markov(n: int, dt_s: float, sigma: float, tau_s: float, seed: int) -> np.ndarray:
    """A stationary first-order Gauss–Markov series [V]."""
    rng = np.random.default_rng(seed)
    a = math.exp(-dt_s / tau_s)
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    w = rng.normal(0.0, sigma * math.sqrt(1.0 - a * a), n)
    for k in range(1, n):
        out[k] = a * out[k - 1] + w[k]
    return out


def _run(p: CellParameters, settings: EkfSettings, soc_offset: float, bias_v: np.ndarray,
         seed: int, v_rc0: list[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SoC error and σ of the EKF on a synthetic drive: exact model + ``bias_v`` + 3 mV noise,
    the true RC voltages starting at ``v_rc0`` (the EKF's at 0 V)."""
    current, temp, time_s = drive_profile(p, N, DT, seed=seed)
    truth = simulate(p, time_s, current, temp, 0.7, v_rc0=v_rc0)
    rng = np.random.default_rng(seed + 1)
    voltage = truth.voltage_v + bias_v + rng.normal(0.0, 0.003, N)
    ekf = SocEkf(p, settings, 0.7 + soc_offset)
    err, sigma = np.empty(N), np.empty(N)
    for k in range(N):
        ekf.step(current[k], float(voltage[k]), temp[k], DT)
        err[k] = ekf.soc - truth.soc[k]
        sigma[k] = ekf.soc_sigma
    return err, sigma


@pytest.mark.parametrize("seed", [1, 2])
def test_bias_state_keeps_the_soc_sigma_honest_under_correlated_model_error(seed: int) -> None:
    """Measured = model + a Gauss–Markov bias (20 mV, 30 s) the cell file states: without the
    bias state the filter counts every sample as independent and its σ collapses (|error| ≤ 2σ
    on under a tenth of the samples); with it, on most samples, and the error is no larger."""
    p = _cell_with_model_error(P50B, BIAS_SIGMA_V)
    bias = _gauss_markov(N, DT, BIAS_SIGMA_V, BIAS_TAU_S, seed)
    settled = np.arange(N) * DT >= 300.0
    old_err, old_sigma = _run(p, OLD, -0.1, bias, seed)
    new_err, new_sigma = _run(p, BIAS, -0.1, bias, seed)
    assert metrics.within_sigma_pct(old_err, old_sigma, settled) < 15.0
    assert metrics.within_sigma_pct(new_err, new_sigma, settled) > 85.0
    rms = [float(np.sqrt(np.mean(e[settled] ** 2))) for e in (old_err, new_err)]
    assert rms[1] < rms[0]


def test_open_loop_branch_as_a_consider_state() -> None:
    """The slow branch's true voltage is 40 mV at the start, the EKF's 0 V: without its
    variance the SoC σ claims a few hundredths of a point while the error is points; with
    ``initial_slow_sigma_v`` the σ covers the error over the first 300 s, and the branch is
    still never corrected (it equals the open-loop model from 0 V), its variance only decaying
    with its own time constant."""
    p = load_cell_parameters(DIAGNOSED)
    start = [0.0] * (p.n_rc - 1) + [0.04]
    window = (np.arange(N) * DT >= 60.0) & (np.arange(N) * DT <= 300.0)
    consider = dataclasses.replace(OLD, initial_slow_sigma_v=0.04)
    for seed in (1, 2):
        old_err, old_sigma = _run(p, OLD, 0.0, np.zeros(N), seed, start)
        new_err, new_sigma = _run(p, consider, 0.0, np.zeros(N), seed, start)
        assert np.max(np.abs(old_err[window])) > 0.02 and np.max(old_sigma[window]) < 0.005
        assert metrics.within_sigma_pct(new_err, new_sigma, window) == 100.0
    current, temp, _ = drive_profile(p, 2000, DT, seed=4)
    ekf, cell = SocEkf(p, consider, 0.6), EcmCell(p, 0.7)
    var0 = ekf.p[-1][-1]
    for k in range(2000):
        ekf.step(current[k], 3.6, temp[k], DT)
        cell.step(current[k], temp[k], DT)
    assert ekf.v_rc_v[-1] == pytest.approx(cell.v_rc_v[-1], rel=1e-9, abs=1e-12)
    assert var0 == pytest.approx(0.04**2)
    assert 0.8 * var0 < ekf.p[-1][-1] < var0  # τ 10⁴ s: 1000 s decay it by e^(−0.2) or so


#: x and P of the filter as it was before these settings existed (the file says how it was made)
BEFORE = Path(__file__).parent / "data" / "ekf_trace_before_coloured_noise.json"


@pytest.mark.parametrize("path", [P50B, DIAGNOSED], ids=["unrolled", "generic"])
def test_new_keys_at_zero_give_the_filter_as_it_was(path: Path) -> None:
    """Every new key at 0 (off): the state and covariance of the recorded earlier filter."""
    p = _cell_with_model_error(path, BIAS_SIGMA_V)
    current, temp, _ = drive_profile(p, 1500, DT, seed=9)
    off = dataclasses.replace(OLD, model_error_bias_tau_s=0.0, initial_slow_sigma_v=0.0,
                              measurement_interval_s=0.0)
    ekf = SocEkf(p, off, 0.7)
    for k in range(1500):
        ekf.step(current[k], 3.7 - 0.02 * current[k], temp[k], DT)
    want = json.loads(BEFORE.read_text(encoding="utf-8"))["traces"][path.stem]
    assert ekf.x == pytest.approx(want["x"], rel=1e-12, abs=1e-15)
    assert np.asarray(ekf.p) == pytest.approx(np.asarray(want["p"]), rel=1e-12, abs=1e-18)
    assert ekf.bias_v == 0.0


def test_decimation_counts_time_through_invalid_voltages() -> None:
    """One fused sample per interval of time: after a gap of invalid voltages longer than the
    interval, the first valid sample is fused."""
    p = _cell_with_model_error(P50B, BIAS_SIGMA_V)
    ekf = SocEkf(p, dataclasses.replace(OLD, measurement_interval_s=5.0), 0.7)
    dt, fused = 0.1, []
    for k in range(400):
        t = k * dt
        valid = not 5.05 <= t < 30.0
        ekf.step(1.0, 3.6, 25.0, dt, voltage_valid=valid)
        if not math.isnan(ekf.nis):
            fused.append(round(t, 1))
    assert fused[:3] == [0.0, 5.0, 30.0]
    assert all(5.0 - dt / 2 <= b - a <= 5.0 + dt / 2 for a, b in itertools.pairwise(fused[2:]))


def test_bias_state_restarts_unknown_and_decays() -> None:
    """At a (re)start b is 0 with variance σ_b²; without measurements it relaxes to 0 with τ_b
    and its variance stays at the stationary σ_b²."""
    p = _cell_with_model_error(P50B, BIAS_SIGMA_V)
    ekf = SocEkf(p, BIAS, 0.7)
    ekf.step(1.0, 3.6, 25.0, DT)
    assert ekf.bias_covariance[-1] < BIAS_SIGMA_V**2  # one update: it learnt a little
    b0 = ekf.bias_v
    assert b0 != 0.0
    for _ in range(int(BIAS_TAU_S / DT)):
        ekf.step(1.0, math.nan, 25.0, DT)
    assert ekf.bias_v == pytest.approx(b0 * math.exp(-1.0), rel=1e-6)
    assert ekf.bias_covariance[-1] == pytest.approx(BIAS_SIGMA_V**2, rel=0.2)
    ekf.reset(0.5)
    assert ekf.bias_v == 0.0 and ekf.bias_covariance == [0.0] * len(ekf.bias_covariance)
    ekf.step(1.0, math.nan, 25.0, DT)
    assert ekf.bias_covariance[-1] == pytest.approx(BIAS_SIGMA_V**2)


def test_bias_state_needs_the_cells_model_error_term() -> None:
    p = dataclasses.replace(load_cell_parameters(P50B), voltage_margin=None)
    with pytest.raises(DataError, match="model_error_bias_tau_s > 0 needs the file's "
                                        "voltage_margin"):
        SocEkf(p, BIAS, 0.5)
    from sim_harness.validate.filterpy_reference import FilterpySocEkf

    with pytest.raises(DataError, match="model_error_bias_tau_s > 0 needs the file's "
                                        "voltage_margin"):
        FilterpySocEkf(p, BIAS, 0.5)  # the oracle refuses it as the filter does
    with pytest.raises(DataError, match="initial_slow_sigma_v > 0 has no branch to act on"):
        SocEkf(load_cell_parameters(P50B), dataclasses.replace(OLD, initial_slow_sigma_v=0.01),
               0.5)  # a 1RC file of τ 15 s: nothing is open loop
    for key in ("model_error_bias_tau_s", "initial_slow_sigma_v"):
        with pytest.raises(ValueError, match=key):
            dataclasses.replace(OLD, **{key: -1.0})


def test_correlation_time_of_a_gauss_markov_series() -> None:
    """``metrics.correlation_time_s`` recovers τ of a first-order Gauss–Markov series."""
    series = _gauss_markov(40000, 0.1, 0.01, 20.0, seed=3)
    mask = np.ones(series.size, dtype=bool)
    assert metrics.correlation_time_s(series, mask, 0.1) == pytest.approx(20.0, rel=0.3)
    white = np.random.default_rng(1).normal(0.0, 1.0, 40000)
    assert metrics.correlation_time_s(white, mask, 0.1) < 0.2
    assert math.isnan(metrics.correlation_time_s(series, np.zeros(series.size, bool), 0.1))


_TRACE = """
import dataclasses, json
from controller.battery import EkfSettings, SocEkf, load_cell_parameters
import controller._compiled as c
out = []
for name in ("molicel_p50b", "panasonic_18650pf_diagnosed"):
    p = load_cell_parameters(f"config/cells/{name}.json")
    slow = 0.03 if name.endswith("diagnosed") else 0.0  # the P50B file has no slow branch
    s = EkfSettings(1e-6, 1e-4, 0.005, 0.2, 0.01, model_error_bias_tau_s=30.0,
                    initial_slow_sigma_v=slow)
    ekf = SocEkf(p, s, 0.8)
    for k in range(2000):
        i = 3.0 if (k // 50) % 3 else -1.0
        ekf.step(i, 3.7 - 0.03 * i - 1e-4 * k, 10.0, 0.1)
    out.append([ekf.x, ekf.p, ekf.bias_v, ekf.bias_covariance, ekf.nis])
print(json.dumps([c.hot_path_is_compiled(), out]))
"""


def test_compiled_filter_equals_the_source_with_the_bias_state() -> None:
    """The mypyc build and the Python source give the same floats (both paths)."""
    built, source = (json.loads(out) for out in stdout_of_both_builds(_TRACE, 120.0))
    assert built[0] is True and source[0] is False
    assert built[1] == source[1]



def test_runtime_passes_the_new_keys_to_the_filter(et17_settings: Any) -> None:
    from controller.runtime.battery_estimator import BatteryEstimator

    ekf = dataclasses.replace(et17_settings.ekf, model_error_bias_tau_s=20.0,
                              initial_slow_sigma_v=0.01, measurement_interval_s=5.0)
    built = BatteryEstimator(dataclasses.replace(et17_settings, ekf=ekf),
                             load_cell_parameters(DIAGNOSED)).ekf_settings
    assert (built.model_error_bias_tau_s, built.initial_slow_sigma_v,
            built.measurement_interval_s) == (20.0, 0.01, 5.0)


def test_run_refuses_a_consider_sigma_without_a_slow_branch_in_one_line(tmp_path: Path) -> None:
    """``ekf.initial_slow_sigma_v`` > 0 with the car's 1RC cell: one line at start (not at the
    first BMS frame), exit 2, and the opened bus is closed again (no shutdown warning)."""
    import subprocess
    import sys

    from tests.conftest import CONFIG_ET17, REPO

    text = CONFIG_ET17.read_text(encoding="utf-8").replace(
        "\n[ekf]", "\n[ekf]\ninitial_slow_sigma_v = 0.01", 1)
    config = tmp_path / "et17.toml"
    for rel, absolute in (('"../dbc/', f'"{REPO}/dbc/'), ('"cells/', f'"{REPO}/config/cells/'),
                          ('"motors/', f'"{REPO}/config/motors/')):
        text = text.replace(rel, absolute)
    config.write_text(text, encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "controller.cli", "run", "--config", str(config),
                           "--interface", "virtual", "--max-ticks", "3"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "initial_slow_sigma_v > 0 has no branch to act on" in lines[0]
