"""Blind cases with an injected effect (sim_harness.diagnose.blind), the sizes' profile-likelihood
intervals, the untouched --score records, the offset/capacity separability check, and the
real-data failing case of a single calibration cycle (docs/diagnose.md)."""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.battery.ecm import simulate
from controller.battery.extensions import CellExtensions, cell_current_vectorised
from controller.battery.params import CellParameters
from controller.battery.tables import Table2D
from controller.cli import main
from sim_harness.diagnose.battery import DRIFT_COSINE_MAX, BatteryProblem, CellData
from sim_harness.diagnose.blind import (
    NEUTRAL,
    BlindRow,
    battery_case,
    both_sized,
    false_positives,
    format_detection,
    format_relative_counts,
    format_rows,
    gain_or_capacity,
    inject_battery,
    named_in_both,
    next_sweep_size,
    relative_mark,
    twin_test,
)
from sim_harness.diagnose.core import run_loop
from sim_harness.diagnose.refit import write_cell_csv
from sim_harness.diagnose.synthetic import (
    CAPACITY_AH,
    HIDDEN,
    battery_pair,
    ocv_table,
    true_cell,
)
from tests.conftest import write_ocv_csv

REPO = Path(__file__).resolve().parents[1]


def _make(cal: object, val: object, model: CellParameters | None = None) -> BatteryProblem:
    soc, ocv = ocv_table()
    return BatteryProblem(cal, val, soc, ocv, CAPACITY_AH, model)  # type: ignore[arg-type]


def _ocv() -> Table2D:
    return _make(*_records()).ocv_table


def _records(seed: int = 11) -> tuple[list[CellData], list[CellData]]:
    """A clean synthetic CAL and VAL (start SoC 0.85 and 0.8)."""
    pair = battery_pair(seed=seed, hidden=())
    return [pair.cal], [pair.val]


# ----------------------------------------------------------------------------- injections
def test_injections_are_the_sensor_faults() -> None:
    (rec,), _ = _records()
    ocv = _ocv()
    assert np.allclose(inject_battery(rec, "current_offset", 0.08, ocv, CAPACITY_AH).current_a,
                       rec.current_a + 0.08)
    assert np.allclose(inject_battery(rec, "current_gain", 1.05, ocv, CAPACITY_AH).current_a,
                       1.05 * rec.current_a)
    assert np.allclose(inject_battery(rec, "ocv_offset", 0.02, ocv, CAPACITY_AH).voltage_v,
                       rec.voltage_v + 0.02)
    faded = inject_battery(rec, "capacity_fade", 0.95, ocv, CAPACITY_AH)
    shift = faded.voltage_v - rec.voltage_v
    assert np.allclose(faded.current_a, rec.current_a)
    assert shift[0] == pytest.approx(0.0, abs=1e-9)  # nothing discharged yet
    net_ah = float(np.sum(rec.current_a * np.diff(rec.time_s, prepend=0.0))) / 3600.0
    assert net_ah > 0 and shift[-1] < -1e-4  # less capacity: deeper in the OCV, lower
    # the lag: a first-order filter on the voltage channel, which for a resistive cell is the
    # model's current lag of the same time constant exactly (a linear filter commutes)
    resistive = replace(rec, voltage_v=3.7 - 0.02 * rec.current_a)
    lagged = inject_battery(resistive, "current_lag", 2.0, ocv, CAPACITY_AH)
    assert np.array_equal(lagged.current_a, rec.current_a)
    dt = np.diff(rec.time_s, prepend=rec.time_s[0])
    i_cell = cell_current_vectorised(CellExtensions(current_lag_s=2.0), dt, rec.current_a)
    assert np.allclose(lagged.voltage_v, 3.7 - 0.02 * i_cell, atol=1e-12)
    assert not np.allclose(lagged.voltage_v, resistive.voltage_v, atol=1e-4)
    with pytest.raises(ValueError, match="unknown injection"):
        inject_battery(rec, "current_delay", 1.0, ocv, CAPACITY_AH)


def test_offset_is_sized_against_the_control_and_named() -> None:
    cal, val = _records()
    row, control = battery_case("synthetic", "current_offset", 0.08, _make, cal, val, _ocv(),
                                CAPACITY_AH, max_steps=1)
    assert row.fitted == pytest.approx(0.08, abs=0.004)
    assert row.ok_size and row.ok_name, row
    assert "current_sensor_offset" in row.named_injected
    assert row.ok_name_on_control and "current_sensor_offset" in row.added_on_control
    # the control is reused for the next effect on the same records
    row2, again = battery_case("synthetic", "ocv_offset", 0.02, _make, cal, val, _ocv(),
                               CAPACITY_AH, control, max_steps=1)
    assert again is control
    assert row2.fitted == pytest.approx(0.02, abs=0.002) and row2.ok_size


def test_gain_and_capacity_fade_are_told_apart_by_the_ir_drop() -> None:
    cal, val = _records()
    gain, control = battery_case("synthetic", "current_gain", 1.05, _make, cal, val, _ocv(),
                                 CAPACITY_AH, max_steps=1)
    fade, _ = battery_case("synthetic", "capacity_fade", 0.95, _make, cal, val, _ocv(),
                           CAPACITY_AH, control, max_steps=1)
    assert gain.r0_ratio == pytest.approx(1 / 1.05, abs=0.01)
    assert fade.r0_ratio == pytest.approx(1.0, abs=0.01)
    assert gain_or_capacity(gain.r0_ratio, 1.05) == "current_gain"
    assert gain_or_capacity(fade.r0_ratio, 1.05) == "capacity_fade"
    assert gain.ok_size and fade.ok_size, (gain, fade)


def test_separability_test_tells_gain_from_fade_where_r_is_held() -> None:
    """On the control's model (R0 not refitted) the injected gain's fit beats the fade's beyond
    the noise on the synthetic records: separable, t > 0; each run's clean control on the
    control's model adds none of the injections' effects."""
    cal, val = _records()
    gain, _ = battery_case("synthetic", "current_gain", 1.05, _make, cal, val, _ocv(),
                           CAPACITY_AH, max_steps=1)
    assert gain.separable_on_control is True and gain.twin_t_on_control > 2.0, gain
    assert not gain.twin_ok_on_control  # separable: only the exact name counts
    assert gain.separable is not None and math.isfinite(gain.twin_t)
    assert not {"current_sensor_offset", "current_sensor_gain", "capacity_error",
                "ocv_offset", "current_lag"} & set(gain.added_on_clean), gain
    prob = _make(cal, val)
    base = prob.fit((), None)
    (t_cap, sep_cap), (t_gain, sep_gain) = (twin_test(prob, base, (), e) for e in
                                            ("capacity_error", "current_sensor_gain"))
    assert t_cap == pytest.approx(-t_gain) and sep_cap == sep_gain  # one test, either side
    fp = false_positives([gain])
    assert "0/1 record sets had an injection's effect added" in fp


def test_on_the_control_model_the_loop_names_each_injection_by_its_own_name() -> None:
    """From the control's fitted model held fixed (its resistances not refitted) a gain also
    scales the IR drop and a fade does not: the loop names each by its exact name, and the
    forced fits against the clean records size it."""
    cal, val = _records()
    control = None
    for effect, size, name in (("current_gain", 1.05, "current_sensor_gain"),
                               ("capacity_fade", 0.95, "capacity_error"),
                               ("current_offset", 0.03, "current_sensor_offset")):
        row, control = battery_case("synthetic", effect, size, _make, cal, val, _ocv(),
                                    CAPACITY_AH, control, max_steps=1)
        assert row.added_on_control == (name,), row
        assert row.ok_name_on_control and row.ok_size_on_control, row
        assert row.fitted_on_control == pytest.approx(size, abs=0.1 * abs(size - (
            1.0 if effect != "current_offset" else 0.0))), row


def test_sensor_corrections_act_on_top_of_a_given_model() -> None:
    """On a given model with its own offset and gain, the effects add to its offset and
    multiply its gain (the increment is what the loop adds)."""
    cal, val = _records()
    plain = _make(cal, val).fit((), None).params
    model = replace(plain, extensions=CellExtensions(current_offset_a=0.05, current_gain=1.02))
    prob = _make(cal, val, model)
    built = prob.build(("current_sensor_offset", "current_sensor_gain"),
                       {"current_offset_a": 0.01, "current_gain": 0.99})
    assert built.extensions is not None
    assert built.extensions.current_offset_a == pytest.approx(0.06)
    assert built.extensions.current_gain == pytest.approx(1.02 * 0.99)


def test_effects_a_given_model_holds_are_not_refitted_as_candidates() -> None:
    """On a model that already holds a surface state or a hysteresis (an earlier diagnosis)
    those are not candidates — a refit would replace their values — while the sensor
    corrections, the capacity and the OCV offset, which act on top of it, stay candidates."""
    cal, val = _records()
    plain = _make(cal, val).fit((), None).params
    assert _make(cal, val, plain).candidates() == _make(cal, val).candidates()
    model = replace(plain, extensions=CellExtensions(
        surface_drop_s=100.0, surface_tau_s=30.0, hysteresis_v=0.01, hysteresis_rate=30.0,
        current_offset_a=0.02))
    cands = _make(cal, val, model).candidates()
    assert "surface_concentration" not in cands and "ocv_hysteresis" not in cands
    # a current lag adds to the model's own (a sensor chain's lag on top of the cell's)
    lagged = replace(plain, extensions=CellExtensions(current_lag_s=0.5))
    problem = _make(cal, val, lagged)
    assert "current_lag" in problem.candidates()
    fit = problem.fit(("current_lag",), None)
    ext = fit.params.extensions
    assert ext is not None
    assert ext.current_lag_s == pytest.approx(0.5 + fit.values["current_lag_s"])
    for kept in ("current_sensor_offset", "current_sensor_gain", "capacity_error",
                 "ocv_offset", "slow_diffusion", "current_lag"):
        assert kept in cands


def test_base_effects_are_in_every_structure_and_not_candidates() -> None:
    cal, val = _records()
    prob = _make(cal, val)
    prob.base_effects = ("slow_diffusion",)
    assert "slow_diffusion" not in prob.candidates()
    base = prob.fit((), None)
    assert base.effects == ("slow_diffusion",) and "tau_slow_s" in base.values
    assert prob.fit(("ocv_offset",), base).effects == ("slow_diffusion", "ocv_offset")


# ----------------------------------------------------------------------------- intervals
def test_profile_interval_brackets_the_hidden_offset() -> None:
    pair = battery_pair(seed=11, hidden=("current_sensor_offset",))
    res = run_loop(_make(pair.cal, pair.val), max_steps=1)
    assert res.steps and res.steps[0].effect == "current_sensor_offset"
    b = res.steps[0].params["current_offset_a"]
    lo, hi = res.steps[0].intervals["current_offset_a"]
    truth = HIDDEN["current_sensor_offset"]["current_offset_a"]
    assert lo < b < hi
    assert lo <= truth <= hi
    assert not lo <= 0.0 <= hi  # the size is told from nothing
    assert res.final_intervals["current_offset_a"] == (lo, hi)


def test_no_separability_note_on_a_varied_record_but_one_on_constant_current() -> None:
    cal, val = _records()
    prob = _make(cal, val)
    base = prob.fit((), None)
    assert prob.drift_cosine(base) < DRIFT_COSINE_MAX
    assert prob.identifiability(base) == []
    # a long steady discharge: elapsed time and charge proportional, no rest
    truth, _ = true_cell({})
    t = np.arange(0.0, 4 * 3600.0, 5.0)
    i = np.full(t.size, 0.2 * CAPACITY_AH)
    temp = np.full(t.size, 25.0)
    v = simulate(truth, t, i, temp, 0.95).voltage_v
    steady = CellData("steady", t, i, v, temp, np.ones(t.size, dtype=bool))
    prob_c = _make([steady], val)
    base_c = prob_c.fit((), None)
    assert prob_c.drift_cosine(base_c) > DRIFT_COSINE_MAX
    (note,) = prob_c.identifiability(base_c)
    assert "nearly collinear" in note


# ----------------------------------------------------------------------------- CLI: --score
def _one_step_args(tmp_path: Path, cal: Path, val: Path) -> tuple[list[str], Path]:
    """The arguments of a one-step quiet ``diagnose battery`` of CAL ``cal`` and VAL ``val``
    (an OCV table written to ``tmp_path``) and the path of its JSON report."""
    ocv = write_ocv_csv(tmp_path / "ocv.csv")
    out = tmp_path / "out.json"
    return (["diagnose", "battery", "--data", str(cal), "--validate", str(val), "--ocv",
             str(ocv), "--capacity-ah", str(CAPACITY_AH), "--max-steps", "1", "--quiet",
             "--json", str(out)], out)


def test_cli_score_records_and_intervals(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    pair = battery_pair(seed=11, hidden=("current_sensor_offset",))
    third = battery_pair(seed=12, hidden=("current_sensor_offset",))
    files = {}
    for name, rec in (("cal", pair.cal), ("val", pair.val), ("score", third.val)):
        files[name] = tmp_path / f"{name}.csv"
        write_cell_csv(files[name], rec.time_s, rec.current_a, rec.voltage_v,
                       rec.temperature_c)
    common, out = _one_step_args(tmp_path, files["cal"], files["val"])
    assert main([*common, "--score", str(files["score"])]) == 0
    text = capsys.readouterr().out
    rep = json.loads(out.read_text())
    assert rep["steps"][0]["effect"] == "current_sensor_offset"
    lo, hi = rep["steps"][0]["params_interval"]["current_offset_a"]
    assert lo < rep["steps"][0]["params"]["current_offset_a"] < hi
    assert rep["final"]["params_interval"]["current_offset_a"] == [lo, hi]
    score = rep["score"]
    assert set(score) == {"baseline", "final"}
    assert score["final"]["rmse"] < 0.5 * score["baseline"]["rmse"]  # the offset holds there
    assert score["baseline"]["rmse"] != rep["baseline"]["rmse"]  # another record
    assert "score records" in text and "95 % interval" in text
    assert rep["inputs"]["score"] == [str(files["score"])]
    # a score record that is also fitted on is refused
    assert main([*common, "--score", str(files["cal"])]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--score" in err and "--data or --validate" in err


# ----------------------------------------------------------------------------- real data
def _data_dir() -> Path | None:
    env = os.environ.get("POWERCTL_DATA")
    d = Path(env) if env else REPO.parent / "shared" / "data"
    return d if (d / "panasonic-18650pf").is_dir() else None


@pytest.fixture(scope="module")
def panasonic_25c(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    data = _data_dir()
    if data is None:
        pytest.skip("Panasonic 18650PF data not found (set POWERCTL_DATA or ../shared/data)")
    from sim_harness.diagnose.realdata import BLIND_RECORDS, panasonic_inputs

    out = tmp_path_factory.mktemp("panasonic")
    names = ("25C_US06", "25C_LA92", "25C_HWFET")
    f1 = panasonic_inputs(data, out, {k: BLIND_RECORDS[k] for k in names[:2]})
    (out / "b5").mkdir()
    f5 = panasonic_inputs(data, out / "b5", {k: BLIND_RECORDS[k] for k in names}, period_s=5.0)
    return {"ocv": f1["ocv"], **{k: f1[k] for k in names[:2]},
            **{f"{k}_5s": f5[k] for k in names}}


def _problem(files: dict[str, Path], cal: list[str], val: str, period: float,
             offset_a: float) -> BatteryProblem:
    from sim_harness.diagnose.battery_data import load_cell_data
    from sim_harness.identify.drive import load_ocv_csv

    ocv = load_ocv_csv(files["ocv"])

    def load(key: str) -> CellData:
        rec = load_cell_data(files[key], 2.9, 2.5, period)
        return replace(rec, current_a=rec.current_a + offset_a)

    return BatteryProblem([load(k) for k in cal], [load(val)], ocv.soc, ocv.ocv_v, 2.9,
                          initial_soc=1.0)


@pytest.mark.data
def test_single_cycle_offset_fit_is_exact_but_absorbs_the_records_own_drift(
        panasonic_25c: dict[str, Path]) -> None:
    """The single-cycle failing case (25 °C, CAL US06, VAL LA92, 1 s, start SoC 1.0, +0.08 A): the
    offset fit recovers the injection exactly against the clean records (−0.080 A), so the
    corrected current and the validation score are the same whatever is injected (183.4 mV);
    the fit fails because one cycle cannot tell the offset from the records' own capacity
    error, which the separability check reports."""
    fits, scores = [], []
    for offset in (0.0, 0.08):
        prob = _problem(panasonic_25c, ["25C_US06"], "25C_LA92", 1.0, offset)
        base = prob.fit((), None)
        fit = prob.fit(("current_sensor_offset",), base)
        fits.append(fit.values["current_offset_a"])
        scores.append(1e3 * float(np.sqrt(np.mean(prob.residual(fit) ** 2))))
        assert prob.drift_cosine(base) > DRIFT_COSINE_MAX
        assert any("nearly collinear" in n for n in prob.identifiability(base))
    assert fits[1] - fits[0] == pytest.approx(-0.08, abs=1e-3)
    assert fits[0] == pytest.approx(0.12, abs=0.01)  # the clean records' own drift, as an offset
    assert scores[0] == pytest.approx(scores[1], abs=0.05)
    assert scores[0] == pytest.approx(183.4, abs=2.0)


@pytest.mark.data
def test_two_calibration_cycles_name_and_size_the_offset(
        panasonic_25c: dict[str, Path]) -> None:
    """With a second CAL cycle of another mean current (US06 + HWFET) the loop names the
    injected +0.08 A offset and sizes it against the control run within 20 %."""
    from sim_harness.diagnose.blind import battery_case

    clean = _problem(panasonic_25c, ["25C_US06_5s", "25C_HWFET_5s"], "25C_LA92_5s", 5.0, 0.0)

    def make(cal: object, val: object, model: CellParameters | None) -> BatteryProblem:
        ocv = clean.ocv_table
        return BatteryProblem(cal, val, ocv.soc_grid, ocv.values[:, 0], 2.9,  # type: ignore[arg-type]
                              model, initial_soc=1.0)

    row, _ = battery_case("25C", "current_offset", 0.08, make, clean.cals, clean.vals,
                          clean.ocv_table, 2.9, max_steps=2)
    assert row.ok_name, row
    assert row.ok_size and math.isfinite(row.fitted), row
    assert clean.drift_cosine(clean.fit((), None)) < DRIFT_COSINE_MAX


@pytest.mark.data
def test_cli_blind_fast_subset_names_and_sizes_on_the_control_model(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``powerctl diagnose blind --fast`` (25 °C, CAL US06 + HWFET, VAL LA92; +0.08 A and a 0.95
    fade; +500 W on one BMW i3 trip pair): prints the table and writes blind.json; the offset
    is named by its own name from both starts and sized; the fade is named on the control's
    model by its own name, or by its twin (the current gain) only where the separability test
    says the records cannot tell them apart, and sized there; the clean control on the
    control's model gets none of the injections' effects (the false-positive check); the
    auxiliary load is sized."""
    data = _data_dir()
    if data is None or not (data / "bmw-i3-real-driving").is_dir():
        pytest.skip("Panasonic 18650PF and BMW i3 data not found (POWERCTL_DATA or ../shared/data)")
    out, plots = tmp_path / "blind", tmp_path / "plots"
    assert main(["diagnose", "blind", "--fast", "--out", str(out), "--data-dir", str(data),
                 "--plots", str(plots), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "from the control's model" in text and "auxiliary_load" in text
    assert "false positives on the clean controls" in text
    res = json.loads((out / "blind.json").read_text())
    rows = {r["effect"]: r for r in res["battery"]}
    assert set(rows) == {"current_offset", "capacity_fade"}
    offset, fade = rows["current_offset"], rows["capacity_fade"]
    assert offset["ok_name_on_control"] and offset["ok_size_on_control"], offset
    assert offset["ok_name"] and offset["ok_size"], offset
    assert fade["ok_size_on_control"], fade
    assert fade["ok_name_on_control"] or (fade["twin_ok_on_control"]
                                          and fade["separable_on_control"] is False), fade
    assert fade["separable"] is not None and fade["separable_on_control"] is not None
    injections = {"current_sensor_offset", "current_sensor_gain", "capacity_error",
                  "ocv_offset", "current_lag"}
    assert not injections & set(offset["added_on_clean"]), offset
    summary = json.loads((out / "summary_blind.json").read_text())
    assert summary["clean_sets_with_an_injection_effect_added_on_control_model"] == 0
    # named relative to the control: the offset from both starts, the fade on the control's
    # model (its twin only where inseparable); counted in the summary
    assert offset["relative"] == offset["relative_on_control"] == "current_sensor_offset"
    assert fade["relative_on_control"] == "capacity_error" or (
        fade["relative_on_control"] == "current_sensor_gain"
        and fade["separable_on_control"] is False), fade
    assert summary["relative_on_control_model"]["exact"] + \
        summary["relative_on_control_model"]["twin"] == 2
    assert "relative, from the baseline: exact / twin / wrong / nothing" in \
        (out / "blind.md").read_text()
    (veh,) = res["vehicle"]
    assert veh["ok_size"], veh
    assert "| injection | cases |" in (out / "blind.md").read_text()
    assert (out / "blind.md").read_text().count("| case |") == 2
    for case in ("25C_CAL_US06_HWFET_current_offset_0_08", "25C_CAL_US06_HWFET_capacity_fade_0_95"):
        for start in ("from_baseline", "on_control_model"):
            assert list((plots / case / start).glob("*.png")), (case, start)


# ----------------------------------------------------------------------------- CLI: control
def test_cli_control_records_name_the_fault_not_the_records_own_effect(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Records with an effect of their own (a slow diffusion branch) and a 0.2 A current offset
    on top; the control is the same records without the offset: with --control-data/--validate
    the loop names the offset, and the records' own effect shows no excess over the control;
    a control that is not the same samples is refused in one line."""
    pair = battery_pair(seed=11, hidden=("slow_diffusion",))
    ocv_table_2d = _ocv()
    files = {}
    for name, rec in (("cal", pair.cal), ("val", pair.val)):
        for tag, r in (("ctrl", rec), ("inj", inject_battery(rec, "current_offset", 0.2,
                                                              ocv_table_2d, CAPACITY_AH))):
            files[f"{name}_{tag}"] = tmp_path / f"{name}_{tag}.csv"
            write_cell_csv(files[f"{name}_{tag}"], r.time_s, r.current_a, r.voltage_v,
                           r.temperature_c)
    common, out = _one_step_args(tmp_path, files["cal_inj"], files["val_inj"])
    assert main([*common, "--control-data", str(files["cal_ctrl"]), "--control-validate",
                 str(files["val_ctrl"])]) == 0
    capsys.readouterr()
    rep = json.loads(out.read_text())
    assert [s["effect"] for s in rep["steps"]] == ["current_sensor_offset"]
    first = {c["effect"]: c for c in rep["candidates"][0]}
    assert first["current_sensor_offset"]["excess_over_control"]["significant"] is True
    assert first["slow_diffusion"]["excess_over_control"]["significant"] is False
    assert rep["inputs"]["control_validate"] == [str(files["val_ctrl"])]
    short = tmp_path / "val_short.csv"
    half = pair.val.time_s.size // 2
    write_cell_csv(short, pair.val.time_s[:half], pair.val.current_a[:half],
                   pair.val.voltage_v[:half], pair.val.temperature_c[:half])
    assert main([*common, "--control-data", str(files["cal_ctrl"]), "--control-validate",
                 str(short)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--control-validate" in err and "same records" in err
    assert main([*common, "--control-data", str(files["cal_ctrl"])]) == 2
    assert "go together" in capsys.readouterr().err


# ----------------------------------------------------------------------------- tables
def _row(case: str, size: float, relative: str, on_control: str, **kw: object) -> BlindRow:
    return BlindRow(case=case, effect="current_offset", injected=size, fitted=size,
                    named_control=(), named_injected=(), ok_name=False, ok_size=True,
                    rmse_control=1.0, rmse_baseline=1.0, rmse_final=1.0, relative=relative,
                    relative_on_control=on_control, **kw)  # type: ignore[arg-type]


def test_relative_marks_counts_and_smallest_size_per_temperature() -> None:
    """exact / twin / wrong / nothing relative to the control, counted per injection, and the
    smallest size named per temperature (every larger size named too)."""
    rows = [_row("25C A", 0.01, "", "ocv_offset"),
            _row("25C A", 0.02, "current_sensor_offset", "current_sensor_offset"),
            _row("25C A", 0.08, "current_sensor_offset", "current_sensor_offset"),
            _row("0C A", 0.02, "", ""), _row("0C A", 0.08, "", "current_sensor_offset")]
    assert [relative_mark(r, False) for r in rows] == ["nothing", "exact", "exact", "nothing",
                                                        "nothing"]
    assert relative_mark(rows[0], True) == "wrong"
    counts = format_relative_counts(rows)
    assert "| current_offset | 5 | 2 / 0 / 0 / 3 | 3 / 0 / 1 / 1 |" in counts
    lines = format_detection(rows).splitlines()
    assert len(lines) == 2 and lines[0].startswith("- 25C current_offset")
    assert lines[0].endswith("relative to the control: 0.02 / 0.02")
    assert lines[1].endswith("relative to the control: none up to 0.08 / 0.08")
    fade = replace(rows[1], effect="capacity_fade", relative="current_sensor_gain",
                   separable=False)
    assert relative_mark(fade, False) == "twin"
    assert relative_mark(replace(fade, separable=True), False) == "wrong"


def test_named_in_both_runs_is_shown_with_its_size_but_not_counted_as_found() -> None:
    """An effect the clean records carry too (the cell's own capacity against the nominal one)
    is named in both runs: the name alone shows nothing. The ``both`` mark needs something
    injected and the size against the control within the tolerance, and it is shown but not
    counted as found (a paired difference of the same records recovers an invertible injection
    at any size); a gain or a fade named as its twin counts only where the records cannot
    separate the two."""
    gain, soc = "current_sensor_gain", ("capacity_error",)
    assert named_in_both(gain, (gain,), (gain,), True)
    assert named_in_both(gain, (gain,), soc, True)  # the control's twin: the same voltage
    assert named_in_both(gain, soc, soc, False)
    assert not named_in_both(gain, soc, soc, True)  # separable: the twin is another effect
    assert not named_in_both(gain, (gain,), (), False)  # not in the control: an exact name
    assert named_in_both("ocv_offset", ("ocv_offset",), ("ocv_offset",), None)
    assert not named_in_both("ocv_offset", ("ocv_offset",), ("current_lag",), None)
    assert both_sized(True, 0.08, 0.07, 0.0) and both_sized(True, 0.95, 0.955, 1.0)
    assert not both_sized(True, 0.08, 0.06, 0.0)  # off by 25 %
    assert not both_sized(True, 0.0, 0.0, 0.0)  # nothing injected: nothing to show
    assert not both_sized(True, 1.0, 1.0, 1.0)
    assert not both_sized(False, 0.08, 0.08, 0.0)
    both = replace(_row("25C A", 0.08, "", "", both_ok=True),
                   named_control=("current_sensor_offset",),
                   named_injected=("current_sensor_offset",))
    off = replace(both, both_ok=False, ok_size=False, fitted=0.01)
    text = format_rows([both, off], "mV")
    rows = [ln for ln in text.splitlines() if ln.startswith("25C A")]
    assert " both " in rows[0] and " ctrl " in rows[1]
    assert "named 0/2 (+ 0 twin where inseparable; 1 both: named in both runs and sized " \
        "against the control, not counted" in text
    lines = format_detection([both, replace(off, injected=0.16)]).splitlines()
    assert lines[0].startswith("- 25C current_offset: 0.08 (b/n; n/n), 0.16 (n/n; n/n)")
    assert "smallest named from the baseline: none up to 0.16" in lines[0]


def test_records_carrying_the_effect_give_both_only_when_something_is_injected() -> None:
    """Synthetic records with a current offset of their own: the control names it, so the
    injected run's name is marked ``both`` (size against the control) — never with nothing
    injected, and never counted as found."""
    from sim_harness.diagnose.blind import _found

    pair = battery_pair(seed=11, hidden=("current_sensor_offset",))
    control = None
    for size, both in ((0.0, False), (0.08, True)):
        row, control = battery_case("synthetic", "current_offset", size, _make, [pair.cal],
                                    [pair.val], _ocv(), CAPACITY_AH, control, max_steps=1)
        assert "current_sensor_offset" in row.named_control, row
        assert row.both_ok is both and not _found(row, False), row


def test_sweep_ladder_goes_up_until_named_every_way_or_the_ceiling() -> None:
    """The detection sweep tries the next larger size only while the largest tried is not
    named in all four ways, and stops at the ladder's ceiling; a fade grows downwards."""
    ladder = (0.08, 0.16, 0.32)
    half = _row("0C A", 0.16, "", "current_sensor_offset", ok_name_on_control=True)
    every = replace(half, relative="current_sensor_offset", ok_name=True)
    assert next_sweep_size("current_offset", ladder, [_row("0C A", 0.02, "", ""), half]) == 0.32
    assert next_sweep_size("current_offset", ladder, [half, _row("0C A", 0.02, "", "")]) == 0.32
    assert next_sweep_size("current_offset", ladder, [every]) is None
    assert next_sweep_size("current_offset", ladder, [replace(half, injected=0.32)]) is None
    lines = format_detection([_row("0C A", 0.02, "", ""), half,
                              _row("0C A", 0.32, "", "")]).splitlines()
    assert lines[0].endswith("smallest named from the baseline: none up to 0.32, from the "
                             "control's model: none up to 0.32; relative to the control: "
                             "none up to 0.32 / none up to 0.32")
    fade = replace(half, effect="capacity_fade", injected=0.9)
    assert next_sweep_size("capacity_fade", (0.9, 0.8), [fade]) == 0.8
    assert next_sweep_size("capacity_fade", (0.9, 0.8), [replace(fade, injected=0.8)]) is None


def test_every_sweep_ceiling_lies_inside_its_candidates_parameter_range() -> None:
    """A ceiling beyond the bounds of the candidate that sizes it would test the bound, not
    the loop (a 4 s lag against the lag candidate's 2 s bound)."""
    from sim_harness.diagnose.battery import PARAMS
    from sim_harness.diagnose.blind import BATTERY_EFFECTS
    from sim_harness.diagnose.realdata import BLIND_SWEEP_UP

    as_param = {"current_offset": lambda x: -x, "current_gain": lambda x: 1.0 / x}
    for effect, ladder in BLIND_SWEEP_UP.items():
        name, param, _ = BATTERY_EFFECTS[effect]
        spec = next(p for p in PARAMS[name] if p.name == param)
        value = as_param.get(effect, lambda x: x)(ladder[-1])
        assert spec.lo <= value <= spec.hi, (effect, ladder[-1], spec)
        assert list(ladder) == sorted(ladder, key=lambda x: abs(x - NEUTRAL[effect]))
