"""``powerctl validate limits`` end to end on a small synthetic record: the JSON keys and values,
the per-window model run equal to stepping the runtime cell, calibration, bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.battery.ecm import EcmCell, simulate
from controller.battery.params import load_cell_parameters
from controller.config.loader import load_settings
from sim_harness.datasets.loaders import load_record
from sim_harness.validate.limits import (
    LimitsOptions,
    cell_pack_settings,
    record_windows,
    run_estimator,
)
from sim_harness.validate.runner import ValidationOptions, mid_start_index, open_loop
from tests.conftest import CONFIG_ET17, REPO

PARAMS = REPO / "config" / "cells" / "panasonic_18650pf_2rc.json"
KEYS = {"rmse_mv", "p99_abs_mv", "low_soc_p99_abs_mv", "optimistic_window_pct", "coverage_pct",
        "nominal_coverage_pct", "n_windows"}


@pytest.fixture(scope="module")
def record_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """15 min at 0.1 s from SoC 0.3 to 0.15: constant discharge blocks, rests and a charge block,
    the voltage from the model itself (so every error is the estimator's)."""
    params = load_cell_parameters(PARAMS)
    t = np.arange(0.0, 900.0, 0.1)
    i = np.zeros_like(t)
    for start, stop, amps in ((20, 140, 2.0), (170, 260, 5.0), (300, 360, -1.5), (400, 560, 3.0),
                              (600, 640, 8.0), (680, 860, 1.0)):
        i[(t >= start) & (t < stop)] = amps
    sim = simulate(params, t, i, 25.0, 0.3)
    path = tmp_path_factory.mktemp("rec") / "synthetic.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c", "soc"])
        for row in zip(t, i, sim.voltage_v, [25.0] * t.size,
                       sim.soc, strict=True):
            w.writerow([f"{x:.6f}" for x in row])
    return path


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "controller.cli", "validate", "limits", *args],
                          capture_output=True, text=True, cwd=REPO, timeout=600)


def test_json_keys_and_values(record_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / "limits.json"
    res = _cli("--params", str(PARAMS), "--data", str(record_csv), "--json", str(out),
               "--jobs", "1", "--tick-stride", "5", "--plots", str(tmp_path / "plots"))
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    assert data["k"] == 2.0
    (row,) = data["files"]
    assert row["file"] == "synthetic.csv" and row["temperature_c"] == 25.0
    assert set(row["horizons"]) == {"2", "10", "30"}
    for key, fig in row["horizons"].items():
        assert set(fig) == KEYS | {"constant_current", "discharge_limit_a"}
        assert set(fig["constant_current"]) == KEYS
        lim = fig["discharge_limit_a"]  # the limit calculator's own, cell level
        assert 0.0 <= lim["p5"] <= lim["median"] <= load_cell_parameters(
            PARAMS).max_discharge_current_a
        assert fig["nominal_coverage_pct"] == pytest.approx(97.725, abs=1e-3)
        assert fig["n_windows"] > 100
        # The record is the model itself: the errors are the EKF's (started 20 points off), and
        # the margin (no model-error term in this file: the SoC term alone) covers them.
        assert 0.0 < fig["rmse_mv"] < 20.0, key
        assert fig["coverage_pct"] >= 97.0, key
        assert fig["optimistic_window_pct"] <= 5.0, key
        assert fig["low_soc_p99_abs_mv"] is not None  # the record ends at SoC 0.15
    cc = row["horizons"]["2"]["constant_current"]
    assert cc["n_windows"] > 50  # the constant blocks
    assert cc["rmse_mv"] < 20.0
    assert row["horizons"]["30"]["constant_current"]["n_windows"] > 0
    (summary,) = data["summary"]
    assert summary["temperature_c"] == 25.0 and summary["n_files"] == 1
    assert summary["horizons"]["10"]["rmse_mv"] == row["horizons"]["10"]["rmse_mv"]
    assert sorted(data["plots"]) == ["coverage.png", "error_vs_soc.png"]
    assert (tmp_path / "plots" / "coverage.png").stat().st_size > 1000


def test_each_window_equals_stepping_the_runtime_cell(record_csv: Path) -> None:
    """The vectorised model run per window gives the numbers of EcmCell stepped sample by
    sample from the same EKF state."""
    params = load_cell_parameters(PARAMS)
    settings = load_settings(CONFIG_ET17)
    record = load_record(record_csv)
    windows = record_windows(params, settings, record, LimitsOptions(tick_stride=97))
    run = open_loop(params, record, ValidationOptions())
    mid = mid_start_index(run.record, run.mask, ValidationOptions().load_current_a)
    trace = run_estimator(cell_pack_settings(settings, params), params, run.record, run.soc_ref,
                          mid, 0.2)
    w = windows.horizons[10.0]
    t, cur, v = record.time_s, record.current_a, record.voltage_v
    checked = 0
    for n, tick in enumerate(w["tick"].astype(int)[::7]):
        row = n * 7
        cell = EcmCell(params, float(trace.soc[tick]), [float(x) for x in trace.v_rc_v[:, tick]])
        end = int(np.searchsorted(t, t[tick] + 10.0 - 1e-6))
        for m in range(tick + 1, end + 1):
            cell.step(float(cur[m]), 25.0, float(t[m] - t[m - 1]))
        stepped = cell.terminal_voltage(float(cur[end]), 25.0)
        assert w["err_v"][row] == pytest.approx(stepped - v[end], abs=1e-9)
        checked += 1
    assert checked >= 5


def test_calibrate_out_writes_a_margin_with_provenance(record_csv: Path, tmp_path: Path) -> None:
    cell_out = tmp_path / "calibrated.json"
    out = tmp_path / "cal.json"
    res = _cli("--params", str(PARAMS), "--data", str(record_csv), "--json", str(out),
               "--jobs", "1", "--tick-stride", "3", "--calibrate-out", str(cell_out))
    assert res.returncode == 0, res.stderr
    cell = load_cell_parameters(cell_out)
    term = cell.voltage_margin
    assert term is not None and term.kind == "calibrated"
    assert term.horizons_s == (2.0, 10.0, 30.0)
    (rec,) = term.provenance["calibration_records"]
    assert rec["name"] == "synthetic.csv"  # a data set's relative name, no machine path
    assert rec["sha256"] == load_record(record_csv).sha256
    assert "/" not in json.dumps(term.provenance["calibration_records"])
    data = json.loads(out.read_text())
    for fig in data["summary"][0]["horizons"].values():
        # calibrated on this record: at least the nominal coverage on it
        assert fig["coverage_pct"] >= fig["nominal_coverage_pct"] - 0.5


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--tick-stride", "0"], "--tick-stride: 0: expected a whole number >= 1"),
        (["--data", "missing.mat"], "missing.mat: file not found"),
        (["--config", "nope.toml"], "nope.toml"),
    ],
)
def test_bad_input_is_a_one_line_error(record_csv: Path, tmp_path: Path, args: list[str],
                                       expected: str) -> None:
    base = {"--params": str(PARAMS), "--data": str(record_csv), "--json": str(tmp_path / "o.json")}
    for flag, value in zip(args[::2], args[1::2], strict=True):
        base[flag] = value
    res = _cli(*[x for kv in base.items() for x in kv], "--jobs", "1")
    assert res.returncode == 2
    assert expected in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
