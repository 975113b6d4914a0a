"""powerctl diagnose battery on several records (one per temperature): the branches' temperature
laws, the R0-following Butler–Volmer charge-transfer term, the CLI with several --data/--validate
files and a known start SoC, and the shipped Panasonic file on its validation cycles
(docs/diagnose.md)."""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.battery.ecm import simulate
from controller.battery.ekf import EkfSettings
from controller.battery.params import load_cell_parameters
from controller.cli import main
from sim_harness.diagnose.battery import BatteryProblem, CellData
from sim_harness.diagnose.core import run_loop
from sim_harness.diagnose.synthetic import (
    CAPACITY_AH,
    SOC_GRID,
    TRUE_BASE,
    battery_pair,
    current_profile,
    ocv_curve,
    ocv_table,
)
from tests.conftest import stepped_cell_voltage

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "config" / "cells" / "panasonic_18650pf_diagnosed.json"
TRUE_SLOW = {"r_slow_ohm": 0.03, "tau_slow_s": 3000.0, "r_slow_activation_k": 3000.0}
RECORD_TEMPS_C = (25.0, 0.0)


def _record(rng: np.random.Generator, params: object, temp_c: float, soc0: float,
            name: str, duration_s: float = 1600.0) -> CellData:
    t, i = current_profile(rng, duration_s)
    temp = temp_c + 1.0 * np.sin(2 * np.pi * t / t[-1])
    sim = simulate(params, t, i, temp, soc0)  # type: ignore[arg-type]
    v = np.round((sim.voltage_v + rng.normal(0.0, 1.5e-3, t.size)) / 1e-3) * 1e-3
    i_obs = np.round((i + rng.normal(0.0, 5e-3, t.size)) / 0.01) * 0.01
    return CellData(name, t, i_obs, v, np.round(temp, 1), np.ones(t.size, dtype=bool))


def _multi_temperature_records(seed: int, soc0_val: float = 0.85
                               ) -> tuple[list[CellData], list[CellData], object]:
    """CAL and VAL at 25 and 0 °C from a 1RC cell whose slow branch follows Arrhenius."""
    rng = np.random.default_rng(seed)
    dummy = [CellData(f"d{k}", np.arange(3.0), np.zeros(3), np.full(3, 3.7), np.full(3, t),
                      np.ones(3, dtype=bool)) for k, t in enumerate(RECORD_TEMPS_C)]
    prob = BatteryProblem(dummy, dummy, SOC_GRID, ocv_curve(SOC_GRID), CAPACITY_AH)
    assert prob.multi_temp
    truth = prob.build(("slow_diffusion",), {**TRUE_BASE, **TRUE_SLOW})
    cal = [_record(rng, truth, t, 0.9, f"cal{t:g}") for t in RECORD_TEMPS_C]
    val = [_record(rng, truth, t, soc0_val, f"val{t:g}") for t in RECORD_TEMPS_C]
    return cal, val, truth


def test_slow_branch_temperature_law_found_from_several_records() -> None:
    cal, val, _ = _multi_temperature_records(seed=21)
    soc, ocv = ocv_table()
    prob = BatteryProblem(cal, val, soc, ocv, CAPACITY_AH)
    assert prob.t_ref_c == pytest.approx(12.0, abs=1.5)
    res = run_loop(prob, max_steps=1)
    assert [s.effect for s in res.steps] == ["slow_diffusion"]
    assert res.steps[0].rmse_after <= 0.5 * res.baseline_stats.rmse
    vals = res.final.values
    assert set(vals) >= {"r_slow_activation_k", "soc0_cal", "soc0_cal_2"}
    assert vals["r_slow_activation_k"] == pytest.approx(3000.0, rel=0.3)
    # the slow branch of the file is a table over temperature: R(0 °C) / R(25 °C) as the law
    r_slow = res.final.params.r_rc_ohm[-1]
    ratio = float(r_slow.evaluate(np.asarray([0.5]), np.asarray([0.0]))[0]
                  / r_slow.evaluate(np.asarray([0.5]), np.asarray([25.0]))[0])
    assert ratio == pytest.approx(np.exp(vals["r_slow_activation_k"]
                                         * (1 / 273.15 - 1 / 298.15)), rel=1e-6)
    assert len(res.final.soc0_vals) == 2


def test_single_temperature_records_keep_one_constant_branch() -> None:
    pair = battery_pair(seed=11, hidden=("slow_diffusion",))
    soc, ocv = ocv_table()
    prob = BatteryProblem([pair.cal], [pair.val], soc, ocv, CAPACITY_AH)
    assert not prob.multi_temp
    assert "r_slow_activation_k" not in [s.name for s in prob.specs(("slow_diffusion",))]


def test_given_start_soc_is_not_fitted() -> None:
    cal, val, _ = _multi_temperature_records(seed=22)
    soc, ocv = ocv_table()
    prob = BatteryProblem(cal, val, soc, ocv, CAPACITY_AH, initial_soc=0.9)
    fit = prob.fit((), None)
    assert not any(k.startswith("soc0") for k in fit.values)
    assert fit.soc0_vals == (0.9, 0.9)


def test_charge_transfer_term_runtime_matches_vectorised() -> None:
    pair = battery_pair(seed=3, hidden=("temperature_dependence", "current_dependent_resistance"),
                        duration_s=600.0)
    ext = pair.truth.extensions
    assert ext is not None and ext.ct_voltage_v > 0.0 and ext.ct_branches == 1
    d = pair.cal
    sim = simulate(pair.truth, d.time_s, d.current_a, d.temperature_c, 0.8)
    v, _ = stepped_cell_voltage(pair.truth, d, 0.8)
    np.testing.assert_allclose(v, sim.voltage_v, atol=1e-9)
    # against the linear model: R0 i becomes V_ct(T) asinh(R0 i / V_ct(T)) (R0 and V_ct per
    # sample from the table and the cell temperature) and the RC branch is driven by the
    # current whose steady drop is V_ct asinh(R1 i / V_ct)
    plain = simulate(replace(pair.truth, extensions=replace(ext, ct_voltage_v=0.0)),
                     d.time_s, d.current_a, d.temperature_c, 0.8)
    r0 = pair.truth.r0_ohm.evaluate(sim.soc, d.temperature_c)
    v_ct = ext.ct_voltage_v * (d.temperature_c + 273.15) / 298.15
    eta = r0 * d.current_a
    no_branch = simulate(replace(pair.truth, extensions=replace(ext, ct_rc_branches=0)),
                         d.time_s, d.current_a, d.temperature_c, 0.8)
    np.testing.assert_allclose(no_branch.voltage_v - plain.voltage_v,
                               eta - v_ct * np.arcsinh(eta / v_ct), atol=1e-9)
    assert np.ptp(r0) > 0.005  # the temperature swing moves R0, so following the table matters
    # the branch: smaller steady drop at large current, so the full law raises V further
    busy = np.abs(d.current_a) > 3.0
    assert np.all((sim.voltage_v - no_branch.voltage_v)[busy & (d.current_a > 0)] > -1e-9)
    assert float(np.max(sim.voltage_v - no_branch.voltage_v)) > 5e-3


def test_charge_transfer_term_keeps_the_small_signal_resistance() -> None:
    """Same slope as the linear tables at small current, a smaller drop at large current."""
    from controller.battery.extensions import CellExtensions, ExtensionState

    state = ExtensionState(CellExtensions(ct_voltage_v=0.05, ct_rc_branches=1))
    r0 = 0.1
    assert abs(state.extra_voltage(1e-3, r0, 25.0)) < 1e-9  # O(i³): no small-signal change
    big = state.extra_voltage(10.0, r0, 25.0)
    assert 0.8 < big < 0.9  # 1 V linear drop → 0.05 asinh(20) ≈ 0.18 V: 0.82 V less drop
    assert state.extra_voltage(-10.0, r0, 25.0) == -big  # odd in the current
    # colder: smaller V_ct (∝ absolute T) → more sublinear at the same R
    assert state.extra_voltage(10.0, r0, -20.0) > big
    # branch input: the small-signal current is unchanged, a large one compressed
    assert abs(state.branch_current(1e-3, 0.05, 25.0) - 1e-3) < 1e-9
    assert state.branch_current(10.0, 0.05, 25.0) < 10.0
    assert CellExtensions(ct_voltage_v=0.0, ct_rc_branches=2).ct_branches == 0  # law off
    with pytest.raises(ValueError, match="whole number"):
        CellExtensions(ct_voltage_v=0.1, ct_rc_branches=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="ct_voltage_v"):
        CellExtensions(ct_voltage_v=5e-324, ct_rc_branches=1)  # a denormal would divide by ~0
    # absolute zero (only garbage input gets there) stays finite
    assert math.isfinite(state.branch_current(10.0, 0.05, -273.15))
    assert math.isfinite(state.extra_voltage(10.0, 0.05, -300.0))


def _measured_v(ekf: object, soc: float, current_a: float, temp_c: float) -> float:
    """The EKF's measured voltage without the RC branches: OCV + ΔV − R0 i [V]."""
    ocv_dv, _, r0, _ = ekf._measurement(soc, current_a, temp_c)  # type: ignore[attr-defined]
    return float(ocv_dv - r0 * current_a)


def test_ekf_measurement_jacobian_matches_a_finite_difference() -> None:
    """∂h/∂SoC (OCV and R0 slopes and the law's R0 term), and its current-dependent part
    h(i) − h(0), equal a central difference of the EKF's own measured voltage, on the shipped
    file, off the grid nodes of the OCV (0.005 steps) and R0 tables (at a node the difference
    averages two segments while the filter takes one)."""
    from controller.battery.ekf import SocEkf

    p = load_cell_parameters(SHIPPED)
    assert p.extensions is not None and p.extensions.ct_branches == 2
    settings = EkfSettings(soc_process_noise=1e-5, rc_process_noise_v=1e-4,
                           voltage_noise_v=0.003, initial_soc_sigma=0.1, initial_rc_sigma_v=0.02)
    ekf = SocEkf(p, settings, 0.5)
    eps = 1e-6

    def fd(soc: float, current: float, temp: float) -> float:
        return (_measured_v(ekf, soc + eps, current, temp)
                - _measured_v(ekf, soc - eps, current, temp)) / (2 * eps)

    law_term = 0.0
    for soc in (0.1213, 0.3337, 0.4721, 0.6618, 0.8736):
        for temp in (-20.0, -7.3, 0.0, 25.0):
            h0 = ekf._measurement(soc, 0.0, temp)[1]
            for current in (-15.0, -3.0, 2.0, 15.0):
                h = ekf._measurement(soc, current, temp)[1]
                assert h == pytest.approx(fd(soc, current, temp), rel=1e-4, abs=1e-6)
                expect = fd(soc, current, temp) - fd(soc, 0.0, temp)
                assert h - h0 == pytest.approx(expect, rel=1e-4, abs=1e-6), (soc, temp, current)
                dr0 = _r0_slope(p, soc, temp)
                law_term = max(law_term, abs(h - h0 + current * dr0))
    assert law_term > 1e-3  # the law's term is exercised (it is not zero on this file)


def _r0_slope(p: object, soc: float, temp: float) -> float:
    """∂R0/∂SoC [Ω] as the EKF's measurement tables give it."""
    from controller.battery.ekf import measurement_tables

    _, _, _, dr0, _ = measurement_tables(p.ocv_v, p.r0_ohm, soc, temp)  # type: ignore[attr-defined]
    return float(dr0)


def test_law_reaches_only_the_fast_branches_of_a_given_file() -> None:
    """A given file that already holds a slow branch: the law drives its fast branches only."""
    from controller.battery.params import ParameterError
    from sim_harness.diagnose.battery import fast_branches

    p = load_cell_parameters(SHIPPED)
    assert p.n_rc == 3 and fast_branches(p) == 2
    two = load_cell_parameters(REPO / "config" / "cells" / "panasonic_18650pf_2rc.json")
    assert fast_branches(two) == 2
    assert p.extensions is not None
    with pytest.raises(ParameterError, match="ct_rc_branches"):
        replace(p, extensions=replace(p.extensions, ct_rc_branches=4))


def test_ekf_drives_the_charge_transfer_branches_like_the_model() -> None:
    """Predict only (no voltage fused): the EKF's SoC and branch voltages follow EcmCell."""
    from controller.battery.ecm import EcmCell
    from controller.battery.ekf import SocEkf

    pair = battery_pair(seed=5, hidden=("current_dependent_resistance", "second_rc"),
                        duration_s=300.0)
    p, d = pair.truth, pair.cal
    assert p.extensions is not None and p.extensions.ct_branches == 1 and p.n_rc == 2
    settings = EkfSettings(soc_process_noise=1e-5, rc_process_noise_v=1e-4,
                           voltage_noise_v=0.003, initial_soc_sigma=0.1, initial_rc_sigma_v=0.02)
    ekf, cell = SocEkf(p, settings, 0.8), EcmCell(p, 0.8)
    for k in range(1, d.n):
        dt = float(d.time_s[k] - d.time_s[k - 1])
        ekf.step(float(d.current_a[k]), math.nan, float(d.temperature_c[k]), dt,
                 voltage_valid=False)
        cell.step(float(d.current_a[k]), float(d.temperature_c[k]), dt)
    assert abs(ekf.soc - cell.soc) < 1e-12
    np.testing.assert_allclose(ekf.v_rc_v, cell.v_rc_v, atol=1e-12)


def _write(path: Path, d: CellData) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c"])
        for row in zip(d.time_s, d.current_a, d.voltage_v, d.temperature_c, strict=True):
            w.writerow([f"{x:.6g}" for x in row])


def test_cli_takes_several_files_and_a_start_soc(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    cal, val, _ = _multi_temperature_records(seed=23, soc0_val=0.9)
    paths: dict[str, list[str]] = {"cal": [], "val": []}
    for kind, recs in (("cal", cal), ("val", val)):
        for r in recs:
            p = tmp_path / f"{r.name}.csv"
            _write(p, r)
            paths[kind].append(str(p))
    ocv = tmp_path / "ocv.csv"
    with ocv.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["soc", "ocv_v"])
        for s, v in zip(*ocv_table(), strict=True):
            w.writerow([f"{s:.6g}", f"{v:.6g}"])
    out, params = tmp_path / "out.json", tmp_path / "final.json"
    rc = main(["diagnose", "battery", "--data", *paths["cal"], "--validate", *paths["val"],
               "--ocv", str(ocv), "--capacity-ah", str(CAPACITY_AH), "--initial-soc", "0.9",
               "--max-steps", "1", "--quiet", "--json", str(out), "--save-params", str(params)])
    assert rc == 0
    rep = json.loads(out.read_text())
    assert [s["effect"] for s in rep["steps"]] == ["slow_diffusion"]
    model = rep["final"]["model"]
    assert len(model["calibration_records"]) == 2 and len(model["validation_records"]) == 2
    per = rep["baseline_model"]["validation_records_rmse_mv"]
    assert len(per) == 2 and max(per) >= rep["baseline"]["rmse"] >= min(per)
    assert rep["inputs"]["initial_soc"] == 0.9 and len(rep["inputs"]["data"]) == 2
    saved = load_cell_parameters(params)
    assert saved.n_rc == 2 and len(saved.provenance["calibration_file"]) == 2
    assert main(["diagnose", "battery", "--data", *paths["cal"], "--validate", paths["val"][0],
                 "--ocv", str(ocv), "--capacity-ah", "2", "--initial-soc", "1.5",
                 "--json", str(out)]) == 2
    assert "--initial-soc 1.5" in capsys.readouterr().err


# ----------------------------------------------------------------------------- real data
def _data_dir() -> Path | None:
    env = os.environ.get("POWERCTL_DATA")
    d = Path(env) if env else REPO.parent / "shared" / "data"
    return d if (d / "panasonic-18650pf").is_dir() else None


#: cycles the file was not calibrated on (CAL: Cycle_1 at 25, 10, 0, −10, −20 °C; the loop scored
#: LA92; Cycle_3, Cycle_4 and US06 were unseen) and bounds 20 % above the open-loop RMSE achieved
#: with the file's measurement chain, as ``validate battery`` scores them (docs/diagnose.md, the
#: shipped Panasonic file)
REAL_CASES = [
    ("0degC/drive_cycles/06-01-17_10.36 0degC_LA92_Pan18650PF.mat", 22.4 * 1.2),
    ("n10degC/drive_cycles/06-07-17_08.39 n10degC_LA92_Pan18650PF.mat", 27.3 * 1.2),
    ("25degC/drive_cycles/03-21-17_09.38 25degC_LA92_Pan18650PF.mat", 10.3 * 1.2),
    ("0degC/drive_cycles/06-01-17_15.36 0degC_Cycle_3_Pan18650PF.mat", 17.8 * 1.2),
    ("n10degC/drive_cycles/06-11-17_08.42 n10degC_Cycle_4_Pan18650PF.mat", 30.7 * 1.2),
    ("n20degC/drive_cycles/06-25-17_10.31 n20degC_US06_Pan18650PF.mat", 49.4 * 1.2),
]


@pytest.mark.parametrize(("rel", "bound_mv"), REAL_CASES)
def test_shipped_panasonic_file_on_validation_cycles(rel: str, bound_mv: float) -> None:
    data = _data_dir()
    if data is None:
        pytest.skip("Panasonic 18650PF data not found (set POWERCTL_DATA or ../shared/data)")
    from controller.battery.ekf import EkfSettings
    from sim_harness.datasets.loaders import load_panasonic_mat
    from sim_harness.datasets.registry import PANASONIC
    from sim_harness.validate.runner import ValidationOptions, validate_record

    params = load_cell_parameters(SHIPPED)
    # tagged with its data set, so the file's measurement chain applies, as in validate
    rec = load_panasonic_mat(data / "panasonic-18650pf" / rel, dataset=PANASONIC)
    settings = EkfSettings(soc_process_noise=1e-6, rc_process_noise_v=1e-4, voltage_noise_v=0.02,
                           initial_soc_sigma=0.2, initial_rc_sigma_v=0.02)
    res = validate_record(params, rec, settings, ValidationOptions(run_ekf=False))
    assert res.current_delay_s > 0.0
    assert res.voltage["rmse"] <= bound_mv, res.voltage


def test_shipped_file_carries_the_base_files_measurement_chain() -> None:
    """The loop's records had the tester's current delay applied (realdata panasonic-multi), so
    the saved file must carry it too, or ``validate battery`` scores it on the records as
    logged (a 1.7 mV worse 25 °C mean for the same tables)."""
    from sim_harness.datasets.measurement import chain_of

    base = chain_of(load_cell_parameters(REPO / "config" / "cells" /
                                         "panasonic_18650pf_2rc.json").provenance)
    shipped = chain_of(load_cell_parameters(SHIPPED).provenance)
    assert base is not None and shipped is not None
    assert shipped == base


def test_loop_records_get_the_current_delay(tmp_path: Path) -> None:
    """``panasonic_inputs`` delays the current before the 1 s block means: with δ the current
    column changes (only where the current changes within a block), voltage and time do not."""
    data = _data_dir()
    if data is None:
        pytest.skip("Panasonic 18650PF data not found (set POWERCTL_DATA or ../shared/data)")
    from sim_harness.diagnose.realdata import PANASONIC_CYCLES, panasonic_inputs

    cycle = {"la92": PANASONIC_CYCLES["25C_LA92"]}
    plain = np.loadtxt(panasonic_inputs(data, tmp_path, cycle)["la92"], delimiter=",",
                       skiprows=1)
    (tmp_path / "d").mkdir()
    delayed = np.loadtxt(panasonic_inputs(data, tmp_path / "d", cycle, 0.0377)["la92"],
                         delimiter=",", skiprows=1)
    assert np.array_equal(plain[:, [0, 2, 3]], delayed[:, [0, 2, 3]])
    changed = np.abs(delayed[:, 1] - plain[:, 1]) > 1e-4
    assert 0.01 < changed.mean() < 0.9
