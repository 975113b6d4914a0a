"""powerctl diagnose battery: hidden-effect recovery, no false discovery, CLI contract, bad input,
and the ECM extensions it adds to controller/battery (runtime == vectorised, file round trip)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from controller.battery.ecm import EcmCell, simulate
from controller.battery.ekf import EkfSettings
from controller.battery.extensions import CellExtensions
from controller.battery.params import CellParameters, load_cell_parameters, save_cell_parameters
from controller.cli import main
from sim_harness.diagnose.battery import CANDIDATES, BatteryProblem, CellData
from sim_harness.diagnose.core import run_loop
from sim_harness.diagnose.synthetic import CAPACITY_AH, HIDDEN, battery_pair, ocv_table
from tests.conftest import stepped_cell_voltage, write_ocv_csv

#: A gain error of the current sensor and a capacity error give the same terminal voltage once
#: the resistances are refitted (both scale ∫I dt / Q; R absorbs the gain): not identifiable
#: from V and I alone, so either name is the right answer for either.
SETTINGS = EkfSettings(soc_process_noise=1e-5, rc_process_noise_v=1e-4, voltage_noise_v=0.003,
                       initial_soc_sigma=0.2, initial_rc_sigma_v=0.02)

EQUIVALENT = {"current_sensor_gain": {"current_sensor_gain", "capacity_error"},
              "capacity_error": {"current_sensor_gain", "capacity_error"}}


def _diagnose(cal: CellData, val: CellData, max_steps: int = 3) -> tuple[list[str], float, float]:
    soc, ocv = ocv_table()
    res = run_loop(BatteryProblem(cal, val, soc, ocv, CAPACITY_AH), max_steps=max_steps)
    final = res.steps[-1].rmse_after if res.steps else res.baseline_stats.rmse
    return [s.effect for s in res.steps], res.baseline_stats.rmse, final


def test_library_vocabulary_is_the_issues() -> None:
    assert set(CANDIDATES) == set(HIDDEN) and len(CANDIDATES) == 14


@pytest.mark.parametrize("effect", sorted(HIDDEN))
def test_names_the_hidden_effect_and_halves_validation_rmse(effect: str) -> None:
    pair = battery_pair(seed=11, hidden=(effect,))
    found, before, after = _diagnose(pair.cal, pair.val, max_steps=1)  # the first step counts
    assert found, f"{effect}: nothing found (baseline RMSE {before:.2f} mV)"
    assert found[0] in EQUIVALENT.get(effect, {effect}), found
    assert after <= 0.5 * before, (before, after)


def test_names_a_pair_of_hidden_effects() -> None:
    hidden = ("slow_diffusion", "charge_direction_resistance")
    pair = battery_pair(seed=5, hidden=hidden)
    found, before, after = _diagnose(pair.cal, pair.val)
    assert set(found[:2]) == set(hidden), found
    assert after <= 0.5 * before


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_hidden_effect_no_discovery(seed: int) -> None:
    pair = battery_pair(seed=seed, hidden=())
    found, before, _ = _diagnose(pair.cal, pair.val)
    assert found == [], found
    assert before < 3.0  # the baseline reaches the noise (1.5 mV + 1 mV quantisation)


# ----------------------------------------------------------------------------- CLI contract
def _write_cell_csv(path: Path, d: CellData, scale_i: float = 1.0) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c"])
        for row in zip(d.time_s, d.current_a * scale_i, d.voltage_v, d.temperature_c,
                       strict=True):
            w.writerow([f"{x:.6g}" for x in row])


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("diag_batt")
    pair = battery_pair(seed=21, hidden=("charge_direction_resistance",), duration_s=1500.0)
    out = {"cal": d / "cal.csv", "val": d / "val.csv", "ocv": d / "ocv.csv", "dir": d}
    _write_cell_csv(out["cal"], pair.cal)
    _write_cell_csv(out["val"], pair.val)
    write_ocv_csv(out["ocv"])
    return out


def test_cli_writes_the_contract_json_plots_and_a_controller_parameter_file(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    d = files["dir"]
    out, plots, params = d / "out.json", d / "plots", d / "final_cell.json"
    code = main(["diagnose", "battery", "--data", str(files["cal"]), "--validate",
                 str(files["val"]), "--ocv", str(files["ocv"]), "--capacity-ah", str(CAPACITY_AH),
                 "--json", str(out), "--plots", str(plots), "--save-params", str(params),
                 "--quiet"])
    assert code == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())
    assert {"model", "baseline", "steps", "final", "unexplained"} <= set(rep)
    assert {"rmse", "mae", "max", "unit"} <= set(rep["baseline"])
    assert rep["baseline"]["unit"] == "mV"
    assert [s["effect"] for s in rep["steps"]][:1] == ["charge_direction_resistance"]
    step = rep["steps"][0]
    assert {"effect", "evidence", "rmse_before", "rmse_after", "params"} <= set(step)
    assert "charge current" in step["evidence"] and "r = " in step["evidence"]
    assert step["rmse_after"] < 0.5 * step["rmse_before"]
    assert 0.3 < step["params"]["charge_r0_ratio"] < 0.5
    assert sorted(p.name for p in plots.iterdir())[0].endswith(".png")
    # the result is a parameter file the controller loads and runs
    cell = load_cell_parameters(params)
    assert cell.extensions is not None and cell.extensions.charge_r0_ratio < 0.5
    model = EcmCell(cell, 0.8)
    model.step(-3.0, 25.0, 1.0)
    assert 3.0 < model.terminal_voltage(-3.0, 25.0) < 4.5


def test_params_baseline_is_used_as_given(files: dict[str, Path],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    d = files["dir"]
    params = d / "final_cell.json"
    if not params.exists():  # run on its own: make the diagnosed file first
        code = main(["diagnose", "battery", "--data", str(files["cal"]), "--validate",
                     str(files["val"]), "--ocv", str(files["ocv"]), "--capacity-ah",
                     str(CAPACITY_AH), "--json", str(d / "first.json"), "--save-params",
                     str(params), "--quiet"])
        assert code == 0, capsys.readouterr().err
    out = d / "out_params.json"
    code = main(["diagnose", "battery", "--data", str(files["cal"]), "--validate",
                 str(files["val"]), "--ocv", str(files["ocv"]), "--capacity-ah", str(CAPACITY_AH),
                 "--params", str(params), "--json", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())
    assert rep["steps"] == []  # the diagnosed model already holds the effect
    assert rep["baseline"]["rmse"] < 3.0


@pytest.mark.parametrize(
    ("kind", "expect"),
    [("missing_column", "missing column"), ("time", "time"),
     ("nan", "NaN"), ("milliamps", "mA")],
)
def test_bad_input_is_one_line_exit_2(files: dict[str, Path], kind: str, expect: str,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    bad = files["dir"] / f"bad_{kind}.csv"
    lines = files["cal"].read_text().splitlines()
    if kind == "missing_column":
        lines = [",".join(r.split(",")[:3]) for r in lines]
    elif kind == "time":
        lines[50], lines[51] = lines[51], lines[50]
    elif kind == "nan":
        r = lines[40].split(",")
        r[2] = "nan"
        lines[40] = ",".join(r)
    bad.write_text("\n".join(lines) + "\n")
    if kind == "milliamps":
        pair = battery_pair(seed=21, hidden=(), duration_s=300.0)
        _write_cell_csv(bad, pair.cal, scale_i=1000.0)
    code = main(["diagnose", "battery", "--data", str(bad), "--validate", str(files["val"]),
                 "--ocv", str(files["ocv"]), "--capacity-ah", str(CAPACITY_AH),
                 "--json", str(files["dir"] / "x.json"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "\n" not in err and expect in err, err


def test_bad_fit_period_is_one_line_exit_2(files: dict[str, Path],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["diagnose", "battery", "--data", str(files["cal"]), "--validate",
                 str(files["val"]), "--ocv", str(files["ocv"]), "--capacity-ah", str(CAPACITY_AH),
                 "--fit-period-s", "0", "--json", str(files["dir"] / "x.json"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "\n" not in err and "--fit-period-s 0" in err, err


def test_fit_period_block_averages_faster_records() -> None:
    from sim_harness.diagnose.battery_data import prepare

    pair = battery_pair(seed=21, hidden=(), duration_s=300.0)
    d = pair.cal
    t = np.arange(0.0, d.time_s[-1] + 1e-9, 0.1)
    i = np.interp(t, d.time_s, d.current_a)
    v = np.interp(t, d.time_s, d.voltage_v)
    temp = np.full(t.size, 25.0)
    fine = prepare("x", t, i, v, temp, CAPACITY_AH, 2.5, fit_period_s=0.2)
    coarse = prepare("x", t, i, v, temp, CAPACITY_AH, 2.5)
    assert abs(fine.n - 5 * coarse.n) <= 5  # 0.2 s blocks against 1 s blocks of 0.1 s samples
    # charge kept: the block means carry the same ampere-hours
    q = float(np.sum(i[1:] * np.diff(t)))
    for rec in (fine, coarse):
        q_rec = float(np.sum(rec.current_a[1:] * np.diff(rec.time_s)))
        assert abs(q_rec - q) < 0.01 * abs(q) + 0.01


# ----------------------------------------------------------------------------- extensions
def test_extensions_runtime_matches_vectorised_and_round_trip(tmp_path: Path) -> None:
    pair = battery_pair(seed=3, hidden=("ocv_hysteresis", "current_dependent_resistance",
                                        "charge_direction_resistance", "current_sensor_offset",
                                        "slow_diffusion", "second_rc"), duration_s=600.0)
    p = pair.truth
    assert p.n_rc == 3 and p.extensions is not None
    d = pair.cal
    sim = simulate(p, d.time_s, d.current_a, d.temperature_c, 0.8)
    v, cell = stepped_cell_voltage(p, d, 0.8)
    np.testing.assert_allclose(v, sim.voltage_v, atol=1e-9)
    assert sim.hysteresis is not None and abs(cell.hysteresis_state - sim.hysteresis[-1]) < 1e-9
    assert np.all(np.abs(sim.hysteresis) <= 1.0) and np.ptp(sim.hysteresis) > 0.5
    path = tmp_path / "cell.json"
    save_cell_parameters(p, path)
    again = load_cell_parameters(path)
    assert again.extensions == p.extensions and again.n_rc == 3


def test_neutral_extensions_change_nothing() -> None:
    pair = battery_pair(seed=4, hidden=(), duration_s=400.0)
    p = pair.truth
    from dataclasses import replace

    d = pair.cal
    a = simulate(p, d.time_s, d.current_a, d.temperature_c, 0.7).voltage_v
    b = simulate(replace(p, extensions=CellExtensions()), d.time_s, d.current_a,
                 d.temperature_c, 0.7).voltage_v
    np.testing.assert_allclose(a, b, atol=1e-12)
    with pytest.raises(ValueError, match="unknown key"):
        CellExtensions.from_dict({"hysteresis_v": 0.01, "colour": 1})


def _ekf_soc(params: CellParameters, d: CellData, soc0: float) -> np.ndarray:
    from controller.battery.ekf import SocEkf

    ekf = SocEkf(params, SETTINGS, soc0)
    out = [ekf.soc]
    for k in range(1, d.n):
        ekf.step(float(d.current_a[k]), float(d.voltage_v[k]), float(d.temperature_c[k]),
                 float(d.time_s[k] - d.time_s[k - 1]))
        out.append(ekf.soc)
    return np.asarray(out)


def test_ekf_runs_the_extensions() -> None:
    """The EKF applies the sensor correction and ΔV (hysteresis propagated open loop): on data
    from a cell with those effects it tracks SoC better than the same EKF without them."""
    from dataclasses import replace

    hidden = ("ocv_hysteresis", "charge_direction_resistance", "current_sensor_offset")
    pair = battery_pair(seed=8, hidden=hidden, duration_s=1200.0)
    truth, d = pair.truth, pair.cal
    ref = simulate(truth, d.time_s, d.current_a, d.temperature_c, 0.85).soc
    with_ext = _ekf_soc(truth, d, 0.65)
    without = _ekf_soc(replace(truth, extensions=None), d, 0.65)
    late = slice(d.n // 3, None)
    err_with = float(np.sqrt(np.mean((with_ext - ref)[late] ** 2)))
    err_without = float(np.sqrt(np.mean((without - ref)[late] ** 2)))
    assert err_with < 0.01 and err_with < 0.5 * err_without, (err_with, err_without)
    neutral = _ekf_soc(replace(truth, extensions=CellExtensions()), d, 0.65)
    np.testing.assert_allclose(neutral, without, atol=1e-12)


def test_ekf_with_three_rc_branches_matches_filterpy() -> None:
    """A 2RC + slow-diffusion cell (n_rc = 3): the generic EKF path equals filterpy to 1e-9."""
    from controller.battery.ekf import SocEkf
    from sim_harness.validate.filterpy_reference import FilterpySocEkf

    pair = battery_pair(seed=9, hidden=("second_rc", "slow_diffusion"), duration_s=600.0)
    p, d = pair.truth, pair.cal
    assert p.n_rc == 3 and p.extensions is None
    ours, ref = SocEkf(p, SETTINGS, 0.7), FilterpySocEkf(p, SETTINGS, 0.7)
    worst = 0.0
    for k in range(1, d.n):
        args = (float(d.current_a[k]), float(d.voltage_v[k]), float(d.temperature_c[k]),
                float(d.time_s[k] - d.time_s[k - 1]))
        valid = not (200 <= k < 230)
        ours.step(*args, voltage_valid=valid)
        ref.step(*args, voltage_valid=valid)
        worst = max(worst, abs(ours.soc - ref.soc),
                    max(abs(a - b) for a, b in zip(ours.v_rc_v, ref.v_rc_v, strict=True)),
                    float(np.max(np.abs(np.asarray(ours.p) - ref.covariance))))
    assert worst < 1e-9, worst
    assert abs(ours.soc - 0.85) < 0.5  # it ran (started 15 points off at a known 0.85)


def test_parameters_refuse_more_than_three_rc_branches() -> None:
    from dataclasses import replace

    from controller.battery.ekf import SocEkf

    p = battery_pair(seed=9, hidden=("second_rc", "slow_diffusion"), duration_s=200.0).truth
    with pytest.raises(ValueError, match="n_rc"):  # CellParameters itself rejects n_rc = 4
        replace(p, n_rc=4, r_rc_ohm=(*p.r_rc_ohm, p.r_rc_ohm[0]),
                tau_rc_s=(*p.tau_rc_s, p.tau_rc_s[0]))
    assert SocEkf(p, SETTINGS, 0.5).soc == 0.5
