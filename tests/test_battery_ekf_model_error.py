"""SoC EKF whose measurement noise follows the cell's model error (``model_error_noise_scale``)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.battery import CellParameters, EkfSettings, SocEkf, load_cell_parameters, simulate
from controller.battery.tables import Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.errors import DataError
from tests.both_builds import stdout_of_both_builds

REPO = Path(__file__).resolve().parents[1]
CELLS = REPO / "config" / "cells"
P50B = CELLS / "molicel_p50b.json"

OLD = EkfSettings(
    soc_process_noise=1e-5,  # the car's setting (config/et17.toml)
    rc_process_noise_v=1e-4,
    voltage_noise_v=0.005,
    initial_soc_sigma=0.2,
    initial_rc_sigma_v=0.01,
)
NEW = dataclasses.replace(OLD, model_error_noise_scale=1.0)

#: The synthetic model error: the measured voltage lies this far below the model [V] once the
#: true SoC is below BIASED_BELOW (a ramp over 0.1 of SoC), and nowhere else.
BIAS_V = 0.04
BIASED_BELOW = 0.6


def _biased_cell() -> CellParameters:
    """P50B with a model-error term that says what the synthetic bias is: 40 mV below SoC 0.55,
    2 mV above 0.65 (one temperature column: clamped in temperature)."""
    p = load_cell_parameters(P50B)
    table = Table2D([0.0, 0.55, 0.65, 1.0], [25.0], [[BIAS_V], [BIAS_V], [0.002], [0.002]])
    term = ModelErrorTerm("calibrated", (2.0,), (table,), {"method": "synthetic (test)"})
    return dataclasses.replace(p, voltage_margin=term)


def _discharge(p: CellParameters) -> tuple[list[float], list[float], np.ndarray, np.ndarray]:
    """1C discharge from SoC 0.9 for 1800 s at 1 s: current, temperature, true SoC and the
    measured voltage (exact model, the bias below BIASED_BELOW, 3 mV noise)."""
    n, dt = 1800, 1.0
    q = float(p.capacity_ah.values.mean())
    current = [q] * n
    temp = [25.0] * n
    time_s = [k * dt for k in range(n)]
    res = simulate(p, time_s, current, temp, 0.9)
    ramp = np.clip((BIASED_BELOW + 0.05 - res.soc) / 0.1, 0.0, 1.0)
    rng = np.random.default_rng(7)
    voltage = res.voltage_v - BIAS_V * ramp + rng.normal(0.0, 0.003, n)
    return current, temp, np.asarray(res.soc), voltage


def _errors(p: CellParameters, settings: EkfSettings, soc0: float) -> np.ndarray:
    current, temp, truth, voltage = _discharge(p)
    ekf = SocEkf(p, settings, soc0)
    err = np.empty(truth.size)
    for k in range(truth.size):
        ekf.step(current[k], float(voltage[k]), temp[k], 1.0)
        err[k] = ekf.soc - truth[k]
    return err


def test_noise_that_follows_the_model_error_keeps_the_estimate_through_a_biased_band() -> None:
    """Started 20 points low, both filters converge on the unbiased upper half; once the truth
    enters the band where the model reads 40 mV high, the old filter (R = σ_v²) follows the
    bias more than 2 points off and stays there, the new one (R grows with the model's stated
    error) coulomb-counts through it and stays within 1 point."""
    p = _biased_cell()
    _, _, truth, _ = _discharge(p)
    assert truth[0] > 0.85 and truth[-1] < 0.45  # crosses into the band
    clean = truth > BIASED_BELOW + 0.05  # no bias here
    band = truth < BIASED_BELOW - 0.05  # the full bias here
    settled = np.arange(truth.size) >= 300
    old = _errors(p, OLD, 0.7)
    new = _errors(p, NEW, 0.7)
    assert np.max(np.abs(old[settled & clean])) < 0.01  # the old filter converged, too
    assert np.max(np.abs(new[settled & clean])) < 0.01
    assert np.abs(old[-1]) > 0.02 and np.mean(np.abs(old[band])) > 0.02  # old: stays off
    assert np.max(np.abs(new[settled])) < 0.01


def test_model_error_noise_needs_the_cells_model_error_term() -> None:
    p = dataclasses.replace(load_cell_parameters(P50B), voltage_margin=None)
    with pytest.raises(DataError, match="model_error_noise_scale > 0 needs the file's "
                                        "voltage_margin"):
        SocEkf(p, NEW, 0.5)
    SocEkf(p, OLD, 0.5)  # off: no term needed


def test_settings_reject_negative_new_keys() -> None:
    with pytest.raises(ValueError, match="model_error_noise_scale"):
        dataclasses.replace(OLD, model_error_noise_scale=-1.0)


_TRACE = """
import dataclasses, json, math
from controller.battery import EkfSettings, SocEkf, load_cell_parameters
import controller._compiled as c
p = load_cell_parameters("config/cells/panasonic_18650pf_diagnosed.json")
s = EkfSettings(1e-6, 1e-4, 0.005, 0.2, 0.01, model_error_noise_scale=2.0)
out = []
for soc0 in (0.9, 0.5):
    ekf = SocEkf(p, s, soc0)
    for k in range(2000):
        i = 3.0 if (k // 50) % 3 else -1.0
        ekf.step(i, 3.7 - 0.03 * i - 1e-4 * k, 10.0, 0.1)
    out.append([ekf.x, ekf.p, ekf.nis])
print(json.dumps([c.hot_path_is_compiled(), out]))
"""


def test_compiled_filter_equals_the_source_with_the_model_error_noise() -> None:
    """The mypyc build and the Python source give the same floats (states, covariance, NIS)."""
    built, source = (json.loads(out) for out in stdout_of_both_builds(_TRACE, 120.0))
    assert built[0] is True and source[0] is False
    assert built[1] == source[1]


@pytest.mark.parametrize("key", ["model_error_noise_scale", "model_error_bias_tau_s"])
def test_runtime_refuses_the_key_for_a_cell_without_a_model_error_term(
        et17_settings: Any, key: str) -> None:
    """``ekf.model_error_noise_scale`` or ``ekf.model_error_bias_tau_s`` > 0 with a cell file
    without ``voltage_margin``: a one-line config error naming the key when the estimator is
    built (at start), not at the first sample."""
    from controller.errors import ConfigError
    from controller.runtime.battery_estimator import BatteryEstimator

    settings = dataclasses.replace(
        et17_settings, ekf=dataclasses.replace(et17_settings.ekf, **{key: 2.0}))
    cell = dataclasses.replace(load_cell_parameters(P50B), voltage_margin=None)
    with pytest.raises(ConfigError, match=f"ekf.{key} = 2 needs a cell file with a "
                                          "voltage_margin"):
        BatteryEstimator(settings, cell)
    BatteryEstimator(settings, load_cell_parameters(P50B))  # its a-priori term is enough
