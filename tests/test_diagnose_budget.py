"""The open-loop error budget (``sim_harness.diagnose.budget``, ``powerctl diagnose battery
--budget``): class assignment and removal arithmetic on synthetic arrays, the command's output and
bad-input contract, and (with the Panasonic data) validate's RMSE for 25 °C Cycle_1."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_harness.diagnose import budget as rb
from tests.conftest import REPO

C_AH = 3.0  # synthetic capacity [Ah]


def _synthetic(n: int = 2000, seed: int = 0) -> dict[str, np.ndarray]:
    """1 s samples, SoC 0.95 → 0, current cycling rest / 0.5 C / 1.5 C / 2.5 C / charge with
    logged steps every 50 samples; small random error; mask ends 100 samples before the end."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    soc = np.linspace(0.95, 0.0, n)
    levels = np.array([0.0, 0.5 * C_AH, 1.5 * C_AH, 2.5 * C_AH, -0.5 * C_AH])
    logged = levels[(np.arange(n) // 50) % levels.size]
    mask = np.ones(n, dtype=bool)
    mask[-100:] = False
    err = 1e-3 * rng.standard_normal(n)
    return {"err_v": err, "mask": mask, "time_s": t, "soc": soc, "current_a": logged.copy(),
            "logged_current_a": logged}


def _classify(d: dict[str, np.ndarray], knee_s: float = 60.0, edge_step_a: float = 0.5) -> Any:
    return rb.classify(d["err_v"], d["mask"], d["time_s"], d["soc"], d["current_a"],
                       d["logged_current_a"], C_AH, knee_s, edge_step_a)


def test_classes_partition_the_evaluated_samples() -> None:
    d = _synthetic()
    cls = _classify(d)
    stack = np.array([cls.classes[k] for k in cls.classes])
    assert (stack.sum(axis=0) == d["mask"].astype(int)).all()  # each evaluated sample once
    for key in ("E", "K", "Fr", "Fd1", "Fd2", "Fd3", "Fc", "Fcl"):
        assert cls.classes[key].any(), key
    # edges: the step sample and the next one
    k = 50
    assert cls.classes["E"][k] and cls.classes["E"][k + 1] and not cls.classes["E"][k + 2]
    assert not cls.classes["E"][k - 1]
    # knee: the last 60 s of the mask, nothing after it
    last = int(np.flatnonzero(d["mask"])[-1])
    assert cls.classes["K"][last] and not cls.classes["K"][last - 61]
    assert not cls.classes["K"][~d["mask"]].any()
    # charge split at SoC 0.15
    assert (d["soc"][cls.classes["Fcl"]] < 0.15).all()
    assert (d["soc"][cls.classes["Fc"]] >= 0.15).all()


def test_shares_sum_to_one_with_any_error() -> None:
    d = _synthetic(seed=3)
    d["err_v"] = d["err_v"] + 0.02 * np.sin(d["time_s"] / 97.0) + 0.005
    sh = rb.shares(d["err_v"], d["mask"], _classify(d))
    assert set(sh) == set(rb.SHARE_KEYS)
    assert sum(sh.values()) == pytest.approx(1.0, abs=1e-12)
    assert min(sh.values()) >= 0.0


def test_spike_at_an_edge_lands_in_e_and_is_interpolated_away() -> None:
    d = _synthetic(seed=1)
    base = rb.rmse_mv(d["err_v"], d["mask"])
    d["err_v"][[250, 251]] += 0.5  # 500 mV at the step at sample 250 and the next sample
    cls = _classify(d)
    assert cls.classes["E"][250] and cls.classes["E"][251]
    sh = rb.shares(d["err_v"], d["mask"], cls)
    assert sh["E"] > 0.95
    rem = rb.removals(d["err_v"], d["mask"], d["soc"], cls)
    assert rem["all"] > 10.0 * base
    assert rem["-E"] == pytest.approx(base, rel=0.05)  # neighbours' error fills the edges


def test_constant_band_offset_lands_in_b1_and_is_subtracted() -> None:
    d = _synthetic(seed=2)
    band = (d["soc"] <= 0.3) & (d["soc"] > 0.15)
    d["err_v"][band] += 0.03
    cls = _classify(d)
    sh = rb.shares(d["err_v"], d["mask"], cls)
    assert sh["B1"] > 0.9
    assert sh["B2"] < 0.05
    rem = rb.removals(d["err_v"], d["mask"], d["soc"], cls)
    # edge samples in the band keep the offset (only the rest R is demeaned)
    assert rem["-B1"] < 0.3 * rem["all"]
    assert rem["-B"] <= rem["-B1"] + 1e-9


def test_offset_outside_the_low_band_lands_in_b2() -> None:
    d = _synthetic(seed=4)
    d["err_v"][d["soc"] > 0.6] -= 0.02
    sh = rb.shares(d["err_v"], d["mask"], _classify(d))
    assert sh["B2"] > 0.9 and sh["B1"] < 0.01


def test_knee_removal_zeroes_the_last_seconds_only() -> None:
    d = _synthetic(seed=5)
    d["err_v"][:] = 0.0
    d["err_v"][1800:1900] = 0.1  # the mask ends at 1899
    cls = _classify(d, knee_s=60.0)
    rem = rb.removals(d["err_v"], d["mask"], d["soc"], cls)
    n = int(d["mask"].sum())
    n_knee = int(cls.classes["K"].sum())
    # samples 1840..1899 minus the edge samples 1850, 1851 (E comes first)
    assert n_knee == 58 and cls.classes["E"][1850] and not cls.classes["K"][1850]
    assert rem["-K"] == pytest.approx(100.0 * np.sqrt((100 - n_knee) / n), rel=1e-9)
    assert rem["-E-K"] <= rem["-K"] + 1e-9


def test_charge_removal_uses_the_band_mean_and_soc_zeroing() -> None:
    d = _synthetic(seed=6)
    d["err_v"][:] = 0.0
    charge = d["logged_current_a"] < 0
    d["err_v"][charge] = 0.04
    cls = _classify(d)
    sh = rb.shares(d["err_v"], d["mask"], cls)
    assert sh["Fc"] + sh["Fcl"] + sh["B1"] + sh["B2"] > 0.75
    rem = rb.removals(d["err_v"], d["mask"], d["soc"], cls)
    b = cls.band_mean_v
    sel = cls.classes["Fc"] | cls.classes["Fcl"]
    expect = np.where(sel, b, d["err_v"])
    assert rem["-Fc"] == pytest.approx(rb.rmse_mv(expect, d["mask"]), rel=1e-12)
    assert rem["-E-K-B-Fc"] <= rem["-E-K-B"] + 1e-9
    low = d["soc"] < 0.1
    assert rem["SoC<0.1 zeroed"] == pytest.approx(
        rb.rmse_mv(np.where(low, 0.0, d["err_v"]), d["mask"]), rel=1e-12)


def test_budget_and_tables_of_a_synthetic_residual() -> None:
    d = _synthetic(seed=7)
    res = rb.Residual(cycle="Cycle_1", file="x.mat", time_s=d["time_s"],
                      current_a=d["current_a"], logged_current_a=d["logged_current_a"],
                      soc=d["soc"], mask=d["mask"], err_v=d["err_v"], capacity_ah=C_AH)
    row = rb.budget(res, 60.0, 0.5)
    assert sum(row["share"].values()) == pytest.approx(1.0, abs=1e-12)
    assert 0.0 < row["soc_lt_0.1_sample_fraction"] < 1.0
    assert list(row["rmse_removed_mv"]) == list(rb.REMOVAL_KEYS)
    t1 = rb.share_table([row])
    t2 = rb.removal_table([row])
    assert "| Cycle_1 |" in t1 and "| 100.0 |" in t1
    assert t2.splitlines()[0].count("|") == len(rb.REMOVAL_KEYS) + 2


def test_current_bins_recover_a_resistance_error_per_bin() -> None:
    """e = −ΔR·I on discharge: each bin's mean error is −ΔR × its current; shares sum to 1."""
    d = _synthetic(seed=3)
    d["err_v"] = -0.01 * np.maximum(d["current_a"], 0.0)  # 10 mΩ too much on discharge only
    res = rb.Residual(cycle="Cycle_1", file="x.mat", time_s=d["time_s"],
                      current_a=d["current_a"], logged_current_a=d["logged_current_a"],
                      soc=d["soc"], mask=d["mask"], err_v=d["err_v"], capacity_ah=C_AH)
    bins = rb.current_bins(res)
    assert bins["charge"][0] == pytest.approx(0.0) and bins["rest"][0] == pytest.approx(0.0)
    assert bins["0-1C"][0] == pytest.approx(-10.0 * 0.5 * C_AH)
    assert bins["1-2C"][0] == pytest.approx(-10.0 * 1.5 * C_AH)
    assert bins["2-4C"][0] == pytest.approx(-10.0 * 2.5 * C_AH)
    assert bins[">4C"] == (None, 0.0)
    assert sum(f for _, f in bins.values()) == pytest.approx(1.0)
    table = rb.current_bin_table(["Cycle_1"], [bins])
    assert "| Cycle_1 |" in table and "| – |" in table


def test_empty_mask_is_a_data_error() -> None:
    from controller.errors import DataError

    d = _synthetic()
    d["mask"][:] = False
    with pytest.raises(DataError):
        _classify(d)


def _powerctl(*args: str, pure: str = "1", **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "controller.cli", "diagnose", "battery", *args],
        cwd=REPO, capture_output=True, text=True, timeout=120, check=False,
        env={**os.environ, "POWERCTL_PURE_PYTHON": pure, **env},
    )


def _synthetic_csv(path: Path, n: int = 1200) -> Path:
    """A generic cell CSV: 1 s rows, current steps 0 / 1 / 3 / −1 A, a linear voltage."""
    t = np.arange(n, dtype=float)
    current = np.array([0.0, 1.0, 3.0, -1.0])[(np.arange(n) // 60) % 4]
    voltage = 4.1 - 0.8 * t / n - 0.03 * current
    rows = ["time_s,current_a,voltage_v,temperature_c"]
    rows += [f"{a:g},{b:g},{c:.6f},25" for a, b, c in zip(t, current, voltage, strict=True)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("pure", ["0", "1"])
def test_budget_of_a_csv_record_prints_tables_and_json(pure: str, tmp_path: Path) -> None:
    import json

    record = _synthetic_csv(tmp_path / "steps.csv")
    out_json = tmp_path / "budget.json"
    out = _powerctl("--budget", "--params",
                    str(REPO / "config" / "cells" / "panasonic_18650pf_2rc.json"),
                    "--validate", str(record), "--current-bins", "--json", str(out_json),
                    pure=pure)
    assert out.returncode == 0, out.stderr
    assert "| steps |" in out.stdout and "RMSE (mV) that remains" in out.stdout
    assert "per bin of the model current" in out.stdout
    doc = json.loads(out_json.read_text(encoding="utf-8"))
    row = doc["cycles"][0]
    assert row["file"] == "steps.csv" and doc["knee_s"] == 60.0
    assert sum(row["share"].values()) == pytest.approx(1.0, abs=1e-9)
    assert set(doc["current_bins"]["steps.csv"]) == {name for name, _, _ in rb.CURRENT_BINS}


@pytest.mark.parametrize("pure", ["0", "1"])
def test_missing_params_file_is_one_line_exit_2(pure: str, tmp_path: Path) -> None:
    record = _synthetic_csv(tmp_path / "r.csv", n=200)
    out = _powerctl("--budget", "--params", str(tmp_path / "absent.json"),
                    "--validate", str(record), pure=pure)
    assert out.returncode == 2
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "absent.json" in lines[0], out.stderr


@pytest.mark.parametrize(("args", "expect"), [
    (["--budget"], "--budget needs --params"),
    (["--budget", "--ocv", "OCV"], "--ocv not expected"),
    (["--budget", "--params", "P", "--choose-by", "per-record"], "--choose-by not expected"),
    (["--budget", "--params", "P", "--choose-by", "median"], "--choose-by"),
    (["--knee-s", "30"], "required: --data, --ocv, --capacity-ah, --json"),
    (["--budget", "--params", "P", "--knee-s", "nan"], "--knee-s must be"),
    (["--budget", "--params", "P", "--edge-step-a", "0"], "--edge-step-a must be"),
])
def test_budget_option_errors_are_one_line_exit_2(args: list[str], expect: str,
                                                   tmp_path: Path) -> None:
    record = _synthetic_csv(tmp_path / "r.csv", n=200)
    ocv = tmp_path / "ocv.csv"
    ocv.write_text("soc,ocv_v\n0,3.0\n1,4.2\n", encoding="utf-8")
    params = str(REPO / "config" / "cells" / "panasonic_18650pf_2rc.json")
    args = [params if a == "P" else str(ocv) if a == "OCV" else a for a in args]
    out = _powerctl(*args, "--validate", str(record))
    assert out.returncode == 2, out.stdout
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], out.stderr


def test_budget_option_without_budget_is_refused(tmp_path: Path) -> None:
    from tests.conftest import write_ocv_csv

    record = _synthetic_csv(tmp_path / "r.csv", n=200)
    ocv = write_ocv_csv(tmp_path / "ocv.csv")
    out = _powerctl("--data", str(record), "--validate", str(record), "--ocv", str(ocv),
                    "--capacity-ah", "3", "--json", str(tmp_path / "o.json"), "--current-bins")
    assert out.returncode == 2
    assert "--current-bins: only with --budget" in out.stderr


def test_no_record_is_a_data_error() -> None:
    from controller.errors import DataError

    with pytest.raises(DataError, match="no record"):
        rb.budget_report("p.json", [], 60.0, 0.5, False)


@pytest.mark.data
def test_cycle_1_rmse_equals_validate() -> None:
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.loaders import load_record
    from sim_harness.datasets.registry import PANASONIC, default_data_dir
    from sim_harness.validate.runner import ValidationOptions, validate_record
    from sim_harness.validate.settings import make_settings

    root = default_data_dir()
    if root is None or not (root / PANASONIC).is_dir():
        pytest.skip("../shared/data/panasonic-18650pf not present (set POWERCTL_DATA)")
    params = load_cell_parameters(REPO / "config" / "cells" / "panasonic_18650pf_2rc.json")
    from sim_harness.datasets.registry import load_registry, validation_drive_cycles

    registry = load_registry()
    files = [registry.path_of(e) for e in validation_drive_cycles(registry, [25.0])]
    path = next(f for f in files if "25degC_Cycle_1_" in f.name)
    record = load_record(path, registry)
    row = rb.budget(rb.residual_of(params, record), 60.0, 0.5)
    ref = validate_record(params, record, make_settings(None, {}),
                          ValidationOptions(run_ekf=False))
    assert row["cycle"] == "Cycle_1"
    assert row["rmse_removed_mv"]["all"] == pytest.approx(ref.voltage["rmse"], abs=0.05)
    assert sum(row["share"].values()) == pytest.approx(1.0, abs=1e-9)
    rem = row["rmse_removed_mv"]
    assert rem["-E-K-B-Fc"] < rem["-E-K-B"] < rem["-E-K"] < rem["all"]
