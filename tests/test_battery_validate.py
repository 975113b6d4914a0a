"""Validation: metrics, open loop + EKF on synthetic data, the CLI/JSON contract, and an accuracy
regression on two Panasonic drive cycles (25 °C and −10 °C, bounds 20 % above achieved figures)."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.battery.ecm import simulate
from controller.battery.ekf import EkfSettings
from controller.battery.params import CellParameters, load_cell_parameters, save_cell_parameters
from controller.battery.tables import Table1D, Table2D
from controller.cli import main
from controller.errors import DataError
from sim_harness.datasets.loaders import load_csv_record
from sim_harness.validate import metrics
from sim_harness.validate.runner import ValidationOptions, validate_record
from sim_harness.validate.settings import DEFAULT_EKF, make_settings

REPO = Path(__file__).resolve().parents[1]
JSON_KEYS = [
    "file",
    "temperature_c",
    "voltage_rmse_mv",
    "voltage_mae_mv",
    "voltage_max_mv",
    "soc_rmse_pct",
    "soc_max_pct",
    "convergence_s",
]


def synthetic_cell() -> CellParameters:
    soc = np.linspace(0.0, 1.0, 11)
    ocv = 3.2 + 0.9 * soc + 0.05 * np.sin(4.0 * soc)
    return CellParameters(
        name="synthetic",
        chemistry="test",
        n_rc=2,
        capacity_ah=Table1D([25.0], [2.0]),
        ocv_v=Table2D(soc, [25.0], ocv.reshape(-1, 1)),
        r0_ohm=Table2D([0.5], [25.0], [[0.03]]),
        r_rc_ohm=(Table2D([0.5], [25.0], [[0.01]]), Table2D([0.5], [25.0], [[0.02]])),
        tau_rc_s=(Table2D([0.5], [25.0], [[2.0]]), Table2D([0.5], [25.0], [[60.0]])),
        voltage_min_v=2.5,
        voltage_max_v=4.2,
        max_discharge_current_a=20.0,
        max_charge_current_a=5.0,
        provenance={"source": "test", "method": "synthetic"},
        nominal_voltage_v=3.6,
    )


def synthetic_csv(path: Path, params: CellParameters, noise_v: float = 0.002) -> None:
    """Full-charge start, 1 s samples, a discharge pattern down to ~30 % SoC."""
    rng = np.random.default_rng(7)
    n = 4000
    t = np.arange(n) * 1.0
    i = np.repeat(rng.choice([0.5, 1.0, 2.0, 4.0, -1.0], size=n // 10), 10)
    i[:30] = 0.0
    sim = simulate(params, t, i, 25.0, 1.0)
    v = sim.voltage_v + rng.normal(0.0, noise_v, n)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c"])
        w.writerows(np.column_stack([t, i, v, np.full(n, 25.0)]).tolist())


def test_limit_and_step_masks() -> None:
    t = np.arange(10.0)
    v = np.array([3.0, 3.0, 2.505, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0])
    mask = metrics.limit_mask(t, v, 2.5, limit_margin_v=0.01, limit_guard_s=3.0)
    assert mask.tolist() == [True, True, False, False, False, False, True, True, True, True]
    i = np.array([0.0, 0.0, 10.0, 10.0, 10.0])
    assert metrics.step_mask(i, 2.9).tolist() == [True, False, False, True, True]


def test_final_hold_ends_the_evaluation() -> None:
    t = np.arange(0.0, 2000.0, 1.0)
    v = np.full(t.size, 3.5)
    v[[100, 1500, 1700, 1900]] = 2.5  # an early touch, then the final hold from 1500 s
    i = np.ones(t.size)
    mask = metrics.limit_mask(t, v, 2.5, current_a=i, hold_gap_s=300.0, limit_guard_s=30.0)
    assert not mask[100:131].any() and mask[131:1500].all()
    assert not mask[1500:].any()


def test_convergence_time() -> None:
    t = np.arange(10.0)
    err = np.array([0.2, 0.1, 0.05, 0.01, 0.03, 0.01, 0.0, 0.0, 0.0, 0.0])
    mask = np.ones(10, dtype=bool)
    assert metrics.convergence_time(t, err, mask, 0) == 5.0
    assert metrics.convergence_time(t, err, mask, 6) == 0.0
    err[-1] = 0.05
    assert metrics.convergence_time(t, err, mask, 0) is None


def test_voltage_errors_spike_free_max() -> None:
    err = np.array([0.01, -0.01, 0.5, 0.01])
    spike_free = np.array([True, True, False, True])
    out = metrics.voltage_errors(err, np.ones(4, dtype=bool), spike_free)
    assert out["max"] == pytest.approx(10.0)
    assert out["max_raw"] == pytest.approx(500.0)
    assert out["rmse"] == pytest.approx(np.sqrt(np.mean(err**2)) * 1e3)


def test_mean_error_by_soc_bands() -> None:
    soc = np.linspace(1.0, 0.0, 1001)
    err = np.where(soc > 0.5, 0.004, -0.010)  # +4 mV above SoC 0.5, -10 mV below
    mask = soc > 0.05  # the last band is masked out
    bands = metrics.mean_error_by_soc(err, soc, mask, edges=(1.0, 0.5, 0.05, 0.0), min_samples=10)
    assert [(b["soc_hi"], b["soc_lo"]) for b in bands] == [(1.0, 0.5), (0.5, 0.05), (0.05, 0.0)]
    assert bands[0]["mean_mv"] == pytest.approx(4.0)
    assert bands[1]["mean_mv"] == pytest.approx(-10.0)
    assert bands[2]["n"] == 0 and bands[2]["mean_mv"] is None


def test_validate_record_on_model_data(tmp_path: Path) -> None:
    params = synthetic_cell()
    path = tmp_path / "synthetic.csv"
    synthetic_csv(path, params)
    record = load_csv_record(path)
    settings = EkfSettings(1e-6, 1e-4, 0.005, 0.2, 0.02)
    res = validate_record(params, record, settings, ValidationOptions(settle_s=60.0))
    row = res.to_json()
    assert list(row)[: len(JSON_KEYS)] == JSON_KEYS
    assert row["voltage_rmse_mv"] == pytest.approx(2.0, rel=0.1)  # only the added noise
    assert row["soc_rmse_pct"] < 1.0
    assert row["convergence_s"] is not None and row["convergence_s"] < 120.0
    minus = row["extra"]["ekf"]["mid_minus"]
    assert minus["convergence_s"] is not None and minus["rmse"] < 1.0
    bands = row["extra"]["voltage_mean_error_by_soc_mv"]
    assert sum(b["n"] for b in bands) > 0
    assert all(b["mean_mv"] is None or abs(b["mean_mv"]) < 2.0 for b in bands)  # no model bias


def test_csv_initial_soc_from_resting_voltage(tmp_path: Path) -> None:
    from sim_harness.datasets.loaders import CellRecord
    from sim_harness.validate.runner import reference_soc

    params = synthetic_cell()
    ocv = params.ocv_v(0.6, 25.0)
    rec = CellRecord(
        name="r",
        source=tmp_path / "r.csv",
        sha256="0" * 64,
        time_s=np.array([0.0, 1.0, 2.0]),
        current_a=np.array([0.0, 2.0, 2.0]),
        voltage_v=np.array([ocv, ocv - 0.1, ocv - 0.1]),
        temperature_c=np.full(3, 25.0),
    )
    soc = reference_soc(params, rec)
    assert soc[0] == pytest.approx(0.6, abs=1e-6)
    assert soc[-1] == pytest.approx(0.6 - 4.0 / 3600.0 / 2.0, abs=1e-6)
    assert reference_soc(params, rec, 0.9)[0] == 0.9
    loaded = CellRecord(**{**rec.__dict__, "current_a": np.array([2.0, 2.0, 2.0])})
    with pytest.raises(DataError, match="initial-soc"):
        reference_soc(params, loaded)


def synthetic_files(tmp_path: Path) -> tuple[Path, Path, Path]:
    """The synthetic cell file, its record (``synthetic_csv``) and a JSON output path."""
    params = synthetic_cell()
    ppath = tmp_path / "cell.json"
    save_cell_parameters(params, ppath)
    data = tmp_path / "synthetic.csv"
    synthetic_csv(data, params)
    return ppath, data, tmp_path / "v.json"


def test_validate_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ppath, data, out = synthetic_files(tmp_path)
    argv = ["validate", "battery", "--params", str(ppath), "--data", str(data), "--json", str(out)]
    assert main([*argv, "--jobs", "1", "--voltage-noise-v", "0.005"]) == 0
    table = capsys.readouterr().out
    assert "synthetic.csv" in table and "25.0 °C" in table
    doc = json.loads(out.read_text())
    assert list(doc["files"][0])[: len(JSON_KEYS)] == JSON_KEYS
    assert doc["ekf_settings"]["voltage_noise_v"] == 0.005
    assert doc["files"][0]["temperature_c"] == 25.0


def test_validate_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = synthetic_cell()
    ppath = tmp_path / "cell.json"
    save_cell_parameters(params, ppath)
    base = ["validate", "battery", "--params", str(ppath)]
    assert main([*base, "--data", str(tmp_path / "none.csv")]) == 2
    assert "not found" in capsys.readouterr().err
    data = tmp_path / "d.csv"
    synthetic_csv(data, params)
    assert main([*base, "--data", str(data), "--voltage-noise-v", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--voltage-noise-v must be > 0" in err and "\n" not in err
    assert (
        main(["validate", "battery", "--params", str(tmp_path / "x.json"), "--data", str(data)])
        == 2
    )
    assert "not found" in capsys.readouterr().err


def test_ekf_settings_from_runtime_config() -> None:
    s = make_settings(str(REPO / "config" / "et17.toml"), {})
    assert s.voltage_noise_v > 0.0
    s2 = make_settings(None, {"voltage_noise_v": 0.03})
    assert s2.voltage_noise_v == 0.03 and s2.soc_process_noise == DEFAULT_EKF["soc_process_noise"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("voltage_noise_v = 'x'\n", r"key 'voltage_noise_v' must be a number, got str"),
        ("[ekf]\nvoltage_noise_v = 0.0\n", r"key 'ekf.voltage_noise_v' must be > 0.0, got 0.0"),
        ("voltage_noise_v = 0.02\nvoltage_nois_v = 0.02\n", r"unknown key 'voltage_nois_v'"),
        ("colour = 1\n", r"no EKF keys found"),
    ],
)
def test_bad_ekf_settings_file_is_a_one_line_config_error(
    tmp_path: Path, text: str, message: str
) -> None:
    from controller.errors import ConfigError

    f = tmp_path / "ekf.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        make_settings(str(f), {})
    assert str(info.value).startswith(str(f)) and "\n" not in str(info.value)
    (tmp_path / "ok.toml").write_text("[ekf]\nvoltage_noise_v = 0.05\n")
    assert make_settings(str(tmp_path / "ok.toml"), {}).voltage_noise_v == 0.05


# ------------------------------------------------------------------ measurement chain (tester skew)
def test_delayed_current_is_fractional_and_keeps_every_sample() -> None:
    from sim_harness.datasets.measurement import delayed_current

    t = np.arange(6) * 0.1
    i = np.array([0.0, 0.0, 4.0, 4.0, 0.0, 0.0])
    d = delayed_current(t, i, 0.025)
    assert d.shape == i.shape
    assert d.tolist() == pytest.approx([0.0, 0.0, 3.0, 4.0, 1.0, 0.0])
    assert delayed_current(t, i, 0.0) is i


def test_chain_applies_to_its_data_set_only(tmp_path: Path) -> None:
    from dataclasses import replace

    from sim_harness.datasets.measurement import applies_to, apply_chain, chain_of

    path = tmp_path / "synthetic.csv"
    synthetic_csv(path, synthetic_cell())
    record = load_csv_record(path)
    chain = chain_of({"measurement_chain": {"dataset": "tester-a", "current_delay_s": 0.03}})
    assert chain is not None and chain.current_delay_s == 0.03
    assert chain_of({}) is None
    assert not applies_to(chain, record)  # a CSV (no registered data set) is used as logged
    assert apply_chain(record, chain) is record
    other = replace(record, dataset="tester-b")
    assert apply_chain(other, chain) is other
    mine = replace(record, dataset="tester-a")
    shifted = apply_chain(mine, chain)
    assert len(shifted) == len(mine) and not np.array_equal(shifted.current_a, mine.current_a)
    with pytest.raises(DataError, match="current_delay_s"):
        chain_of({"measurement_chain": {"dataset": "tester-a"}})
    with pytest.raises(DataError, match="implausible"):
        chain_of({"measurement_chain": {"dataset": "tester-a", "current_delay_s": 5.0}})


def test_validation_applies_the_chain_of_the_parameter_file(tmp_path: Path) -> None:
    """A record whose voltage lags its logged current: the chain removes the edge spikes."""
    from dataclasses import replace

    from sim_harness.datasets.measurement import delayed_current

    params = synthetic_cell()
    path = tmp_path / "synthetic.csv"
    synthetic_csv(path, params, noise_v=0.0)
    logged = load_csv_record(path)
    t = np.arange(logged.time_s.size) * 0.1  # 0.1 s samples, as the Panasonic tester
    true = simulate(params, t, delayed_current(t, logged.current_a, 0.04), 25.0, 1.0).voltage_v
    record = replace(logged, time_s=t, voltage_v=true, dataset="tester-a")
    chained = replace(
        params,
        provenance={
            **params.provenance,
            "measurement_chain": {"dataset": "tester-a", "current_delay_s": 0.04},
        },
    )
    settings = EkfSettings(1e-6, 1e-4, 0.005, 0.2, 0.02)
    opts = ValidationOptions(settle_s=60.0, run_ekf=False)
    with_chain = validate_record(chained, record, settings, opts).to_json()
    as_logged = validate_record(
        chained, record, settings, replace(opts, measurement_chain=False)
    ).to_json()
    assert with_chain["extra"]["current_delay_s"] == 0.04
    assert as_logged["extra"]["current_delay_s"] == 0.0
    assert with_chain["voltage_rmse_mv"] < 0.01 < as_logged["voltage_rmse_mv"]
    assert with_chain["extra"]["n_samples"] == as_logged["extra"]["n_samples"] == len(record)


# --------------------------------------------------------------------------- Panasonic regression
#: Achieved with config/cells/panasonic_18650pf_2rc.json (its measurement chain applied) and the
#: default EKF settings (``powerctl validate battery --params
#: config/cells/panasonic_18650pf_2rc.json --drive-cycles``); the bounds are 20 % above these.
ACHIEVED = {
    "25degC_US06": {"voltage_rmse_mv": 25.26, "soc_rmse_pct": 0.84, "convergence_s": 50.99},
    "n10degC_US06": {"voltage_rmse_mv": 73.19, "soc_rmse_pct": 3.98},
}


@pytest.mark.data
@pytest.mark.parametrize("name", sorted(ACHIEVED))
def test_panasonic_accuracy_regression(name: str) -> None:
    from sim_harness.datasets.loaders import load_record
    from sim_harness.datasets.registry import PANASONIC, default_data_dir, load_registry

    root = default_data_dir()
    if root is None or not (root / PANASONIC).is_dir():
        pytest.skip("../shared/data/panasonic-18650pf not present (set POWERCTL_DATA)")
    reg = load_registry(root)
    entry = reg.one(dataset=PANASONIC, test="drive_cycles", contains=name)
    record = load_record(reg.verify(entry), reg)
    params = load_cell_parameters(REPO / "config" / "cells" / "panasonic_18650pf_2rc.json")
    res = validate_record(params, record, make_settings(None, {})).to_json()
    assert (
        res["extra"]["current_delay_s"] == params.provenance["measurement_chain"]["current_delay_s"]
    )
    for key, achieved in ACHIEVED[name].items():
        assert res[key] is not None and res[key] <= 1.2 * achieved, (key, res[key], achieved)
    assert res["voltage_max_mv"] is not None and res["voltage_max_mv"] > res["voltage_rmse_mv"]


def test_drive_cycles_at_an_ambient_with_none_lists_the_available_ones(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.test_datasets import make_dataset

    make_dataset(tmp_path)  # one drive cycle, at 25 °C
    ppath = tmp_path / "cell.json"
    save_cell_parameters(synthetic_cell(), ppath)
    argv = ["validate", "battery", "--params", str(ppath), "--drive-cycles",
            "--data-dir", str(tmp_path), "--temperatures", "30"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "no registered drive cycle" in err and "30" in err and "available (°C): 25" in err
    assert "nothing to validate" not in err


def test_records_the_file_was_fitted_or_chosen_on_are_marked_and_left_out_of_the_summary(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sim_harness.datasets.registry import sha256_of

    params = synthetic_cell()
    data = [tmp_path / f"{name}.csv" for name in ("cal", "val", "unseen")]
    for k, path in enumerate(data):
        synthetic_csv(path, params, noise_v=0.002 + 0.001 * k)  # three different records
    params = CellParameters(**{**params.__dict__, "provenance": {
        "source": "test", "method": "synthetic",
        "calibration_file": [f"some/folder/{data[0].name}"],  # the diagnose route: names
        "validation_records": {f"x/{data[1].name}": sha256_of(data[1])},  # the refit route
    }})
    ppath = tmp_path / "cell.json"
    save_cell_parameters(params, ppath)
    out = tmp_path / "v.json"
    assert main(["validate", "battery", "--params", str(ppath), "--data", *map(str, data),
                 "--json", str(out), "--jobs", "1", "--no-ekf"]) == 0
    table = capsys.readouterr().out
    marks = {line.split()[0]: line.split()[-1] for line in table.splitlines()
             if line.startswith(("cal.csv", "val.csv", "unseen.csv"))}
    assert marks == {"cal.csv": "fit", "val.csv": "chose", "unseen.csv": "-"}
    assert "n=1 unseen (2 seen by the fit left out)" in table
    doc = json.loads(out.read_text())
    flags = {f["file"]: (f["seen_by_fit"], f["seen_as"]) for f in doc["files"]}
    assert flags == {"cal.csv": (True, "fit"), "val.csv": (True, "chose"),
                     "unseen.csv": (False, None)}
    (summary,) = doc["summary"]
    assert summary["n_files"] == 1 and summary["n_seen_by_fit"] == 2
    unseen = next(f for f in doc["files"] if f["file"] == "unseen.csv")
    assert summary["voltage_rmse_mv"]["mean"] == pytest.approx(unseen["voltage_rmse_mv"],
                                                               abs=1e-3)


def test_evaluated_span_after_a_start() -> None:
    t = np.arange(10.0)
    mask = np.ones(10, dtype=bool)
    mask[8:] = False
    assert metrics.evaluated_span_s(t, mask, 2) == 5.0
    assert metrics.evaluated_span_s(t, mask, 9) == 0.0


def test_short_record_after_the_restart_is_not_evaluable_not_never(tmp_path: Path) -> None:
    """A window longer than the record's evaluated span after the mid-record start: the row says
    "not evaluable" and the summary counts it there, not as "not converged"."""
    from sim_harness.validate.battery_files import summarize

    params = synthetic_cell()
    path = tmp_path / "rec.csv"
    synthetic_csv(path, params)
    record = load_csv_record(path)
    settings = make_settings(None, {})
    ok = validate_record(params, record, settings, ValidationOptions()).to_json()
    assert ok["convergence_evaluable"] is True
    short = validate_record(params, record, settings,
                            ValidationOptions(converge_window_s=1e5)).to_json()
    assert short["convergence_evaluable"] is False
    for row, seen in ((ok, None), (short, None)):
        row["seen_by_fit"], row["seen_as"] = False, seen
    (s_ok,) = summarize([ok])
    (s_short,) = summarize([short], 1e5)
    assert (s_ok["n_not_evaluable"], s_short["n_not_evaluable"]) == (0, 1)
    assert s_ok["n_converged_in_window"] == 1  # both mid starts converge within 300 s here
    never = dict(short, convergence_s=None)
    assert summarize([never], 1e5)[0]["n_not_converged"] == 0  # not evaluable is not "never"


def test_split_needs_drive_cycles(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    ppath = tmp_path / "cell.json"
    save_cell_parameters(synthetic_cell(), ppath)
    data = tmp_path / "rec.csv"
    synthetic_csv(data, synthetic_cell())
    assert main(["validate", "battery", "--params", str(ppath), "--data", str(data),
                 "--split", str(REPO / "config" / "splits" / "panasonic_18650pf.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--split selects among the drive cycles" in err


def test_split_keeps_the_score_records_only(capsys: pytest.CaptureFixture[str]) -> None:
    """On the registered Panasonic data: ``--split`` with the default role keeps the SCORE
    records of the chosen ambient and nothing else (open loop, one ambient, to stay short)."""
    from sim_harness.datasets.registry import default_data_dir

    if default_data_dir() is None:
        pytest.skip("the shared data folder is not here: no registered drive cycles to select")
    argv = ["validate", "battery", "--params",
            str(REPO / "config" / "cells" / "panasonic_18650pf_2rc.json"), "--drive-cycles",
            "--temperatures", "25", "--split",
            str(REPO / "config" / "splits" / "panasonic_18650pf.toml"), "--no-ekf",
            "--jobs", "1", "--quiet"]
    assert main(argv) == 0
    rows = [line.split()[1] for line in capsys.readouterr().out.splitlines()
            if line.endswith("-") and "25degC_" in line]
    assert sorted(rows) == [f"25degC_{c}_Pan18650PF.mat" for c in ("Cycle_4", "HWFTb", "NN",
                                                                     "US06")]


def _diagnosed_record(tmp_path: Path, seed: int, n: int, levels: tuple[float, ...],
                      soc0: float = 1.0, v_slow0: float = 0.0,
                      rest_s: int = 0) -> tuple[CellParameters, Any]:
    """A 0 °C record of the diagnosed model (slow branch τ 10⁴ s), ``n`` 1 s samples of 20 s
    steps among ``levels`` [A] after ``rest_s`` at rest, started at ``soc0`` with its slow
    branch at ``v_slow0`` [V] (e.g. a drive cycle after a charge and a short rest), 2 mV noise."""
    params = load_cell_parameters(REPO / "config" / "cells" / "panasonic_18650pf_diagnosed.json")
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1.0
    i = np.repeat(rng.choice(levels, size=n // 20), 20)
    i[:rest_s] = 0.0
    v_rc0 = [0.0] * (params.n_rc - 1) + [v_slow0]
    sim = simulate(params, t, i, 0.0, soc0, v_rc0)
    path = tmp_path / "diag.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c"])
        w.writerows(np.column_stack([t, i, sim.voltage_v + rng.normal(0, 0.002, n),
                                     np.zeros(n)]).tolist())
    return params, load_csv_record(path)


#: current levels of the start-state records [A]
_LEVELS = (0.0, 1.0, 2.0, 3.0)


def test_slow_branch_seed_shows_what_the_unknown_slow_state_costs(tmp_path: Path) -> None:
    """On records of the diagnosed model itself (slow branch τ 10⁴ s, open loop in the EKF):
    mid-record the model's slow branch carries a voltage the EKF starts at 0 V, which holds the
    SoC off; ``seed_slow_branches`` starts it at the model's value and the offset goes."""
    params, record = _diagnosed_record(tmp_path, 5, 6000, (1.0, 2.0, 4.0, 0.5), rest_s=30)
    settings = make_settings(None, {})
    opts = ValidationOptions(initial_soc=1.0)
    plain = validate_record(params, record, settings, opts).ekf
    seeded = validate_record(params, record, settings,
                             dataclasses.replace(opts, seed_slow_branches=True)).ekf
    assert plain["start_plus"]["slow_branch_v_at_start_mv"] == 0.0
    assert plain["mid_plus"]["slow_branch_v_at_start_mv"] > 10.0  # tens of mV at 0 °C
    for key in ("mid_plus", "mid_minus"):  # about 40 mV: 6.6 points low, seeded 0.6
        assert plain[key]["error_at_window_pct"] < -4.0
        assert abs(seeded[key]["error_at_window_pct"]) < 1.0
    assert plain["mid_plus"]["sigma_at_window_pct"] < 0.5  # its σ claims it is sure: collapsed


def test_start_state_fit_recovers_a_polarised_start(tmp_path: Path) -> None:
    """A record that starts with its slow branch at −20 mV and 1.5 points below the protocol's
    start SoC: the protocol's open loop is biased; the start-state fit reads both back and
    leaves only the noise, the single fits a part of it."""
    params, record = _diagnosed_record(tmp_path, 9, 5000, _LEVELS, 0.985, -0.020)
    opts = ValidationOptions(initial_soc=1.0, run_ekf=False, fit_start_state=True)
    row = validate_record(params, record, make_settings(None, {}), opts).to_json()
    fits = row["extra"]["start_state"]
    assert fits["reference"]["rmse_mv"] > 10.0  # the unknown start state costs > 10 mV
    assert fits["both"]["soc0"] == pytest.approx(0.985, abs=0.002)
    assert fits["both"]["slow_branch_v0_mv"] == pytest.approx(-20.0, abs=2.0)
    assert fits["both"]["rmse_mv"] == pytest.approx(2.0, rel=0.1)  # the added noise
    for single in ("soc", "slow_branch"):
        assert 2.2 < fits[single]["rmse_mv"] < fits["reference"]["rmse_mv"]
    assert fits["reference"]["rmse_mv"] == pytest.approx(row["voltage_rmse_mv"], abs=0.01)


def test_start_state_fit_of_a_record_started_as_the_protocol_says(tmp_path: Path) -> None:
    """Nothing to explain: every fit stays at the protocol's start; a file without a slow
    branch gets the start-SoC fit only."""
    params, record = _diagnosed_record(tmp_path, 9, 5000, _LEVELS)
    opts = ValidationOptions(initial_soc=1.0, run_ekf=False, fit_start_state=True)
    fits = validate_record(params, record, make_settings(None, {}), opts).start_state
    assert fits is not None
    assert fits["both"]["soc0"] == pytest.approx(1.0, abs=0.002)
    assert abs(fits["both"]["slow_branch_v0_mv"]) < 2.0
    assert fits["both"]["rmse_mv"] == pytest.approx(fits["reference"]["rmse_mv"], rel=0.02)
    plain = synthetic_cell()
    path = tmp_path / "synthetic.csv"
    synthetic_csv(path, plain)
    fits = validate_record(plain, load_csv_record(path), make_settings(None, {}), opts).start_state
    assert fits is not None
    assert fits["slow_branch"] is None and fits["both"] is None
    assert fits["soc"]["soc0"] == pytest.approx(1.0, abs=0.002)


def test_start_state_cli_prints_and_writes_the_fits(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    p_path, data, out = synthetic_files(tmp_path)
    assert main(["validate", "battery", "--params", str(p_path), "--data", str(data), "--no-ekf",
                 "--fit-start-state", "--initial-soc", "1.0", "--json", str(out),
                 "--jobs", "1"]) == 0
    text = capsys.readouterr().out
    assert "start state fitted on each record" in text and "no slow branch" in text
    row = json.loads(out.read_text())["files"][0]
    assert row["extra"]["start_state"]["soc"]["soc0"] == pytest.approx(1.0, abs=0.002)
    assert json.loads(out.read_text())["protocol"]["fit_start_state"] is True
