"""powerctl diagnose thermal: hidden heat sources/paths in synthetic motor logs, CLI contract."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.thermal.lptn import ExtraLosses
from controller.thermal.model import MotorThermalModel
from controller.thermal.params import load_motor_thermal_parameters
from sim_harness.diagnose.core import FloatArray, run_loop
from sim_harness.diagnose.synthetic import THERMAL_HIDDEN, thermal_pair
from sim_harness.diagnose.thermal import (
    CANDIDATES,
    STEP_S,
    ThermalData,
    ThermalProblem,
    per_step,
    write_motor_file,
)

CONFIG = str(Path(__file__).resolve().parents[1] / "config" / "et17.toml")


def _run(seed: int, hidden: tuple[str, ...],
         max_steps: int = 3) -> tuple[list[str], float, float, dict[str, float]]:
    setup, cal, val = thermal_pair(seed, hidden, CONFIG, duration_s=1200.0)
    res = run_loop(ThermalProblem(cal, val, setup), max_steps=max_steps)
    final = res.steps[-1].rmse_after if res.steps else res.baseline_stats.rmse
    return [s.effect for s in res.steps], res.baseline_stats.rmse, final, res.final.values


def test_vocabulary_and_iron_loss_formula() -> None:
    assert set(CANDIDATES) == set(THERMAL_HIDDEN)
    lo = ExtraLosses(pole_pairs=10, k_h_w_per_hz=0.1, k_e_w_per_hz2=1e-4, k_ac_per_hz2=2e-6,
                     iron_share=(1.0,))
    speed = np.array([6000.0, -6000.0, 0.0, 1234.5])
    assert per_step(lo.frequency_hz, speed)[0] == pytest.approx(1000.0)
    assert per_step(lo.iron_loss_w, speed)[:2] == pytest.approx([0.1 * 1000 + 1e-4 * 1e6] * 2)
    # the vectorised call is the controller's scalar formula, step by step
    for method in (lo.frequency_hz, lo.iron_loss_w, lo.ac_factor):
        assert per_step(method, speed).tolist() == [method(float(n)) for n in speed]


@pytest.mark.parametrize("effect", ["iron_loss", "ac_copper_loss", "ambient_exchange"])
def test_names_the_hidden_heat_effect(effect: str) -> None:
    found, before, after, _ = _run(1, (effect,), max_steps=1)
    assert found[:1] == [effect], found
    assert after <= 0.5 * before, (before, after)


def test_names_a_pair_of_heat_sources() -> None:
    found, before, after, values = _run(1, ("iron_loss", "ac_copper_loss"), max_steps=2)
    assert set(found) == {"iron_loss", "ac_copper_loss"}, found
    assert after <= 0.5 * before
    assert values["k_ac_per_hz2"] == pytest.approx(2.0e-6, rel=0.2)


def test_names_a_source_and_a_path_that_offset_each_other() -> None:
    """Iron heat and an ambient path cancel in part: each alone makes the validation worse (the
    baseline's convection scale has absorbed their sum), so only the loop's pair search finds
    them — as two steps, the first marked as added with the second."""
    found, before, after, values = _run(5, ("iron_loss", "ambient_exchange"), max_steps=2)
    assert set(found) == {"iron_loss", "ambient_exchange"}, found
    assert after <= 0.5 * before
    assert values["ambient_g_w_k"] == pytest.approx(8.0, rel=0.25)


def test_coolant_coupling_is_absorbed_by_the_calibrated_convection() -> None:
    """A series coolant-to-housing resistance is what the baseline's convection scale already
    fits: the baseline comes close to the noise (0.1 K) and no other effect is named (the
    small dynamic difference — the contact sits before the hub's heat capacity — may still
    earn coolant_coupling itself a step)."""
    found, before, _, values = _run(2, ("coolant_coupling",))
    assert set(found) <= {"coolant_coupling"} and before < 0.25
    if not found:
        assert values["convection_scale"] < 1.0  # truth 1.4: it took up the extra resistance


def test_no_hidden_effect_no_discovery() -> None:
    found, before, _, values = _run(3, ())
    assert found == [] and before < 0.2
    assert values["convection_scale"] == pytest.approx(1.4, rel=0.05)


def _write(path: Path, d: ThermalData) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "i_rms_a", "speed_rpm", "coolant_c", "winding_c"])
        for row in zip(d.time_s, d.i_rms_a, d.speed_rpm, d.coolant_c, d.winding_c, strict=True):
            w.writerow([f"{x:.6g}" for x in row])


def test_cli_contract_and_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, cal, val = thermal_pair(4, ("iron_loss",), CONFIG, duration_s=800.0)
    c, v, out = tmp_path / "cal.csv", tmp_path / "val.csv", tmp_path / "out.json"
    _write(c, cal)
    _write(v, val)
    motor = tmp_path / "motor.toml"
    code = main(["diagnose", "thermal", "--data", str(c), "--validate", str(v), "--config",
                 CONFIG, "--json", str(out), "--max-steps", "1", "--quiet",
                 "--save-params", str(motor)])
    assert code == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())
    assert rep["baseline"]["unit"] == "K"
    assert rep["steps"][0]["effect"] == "iron_loss"
    assert {"k_h_w_per_hz", "k_e_w_per_hz2"} <= set(rep["steps"][0]["params"])
    assert rep["final"]["model"]["losses"]["k_h_w_per_hz"] > 0
    from controller.thermal.params import load_motor_thermal_parameters

    saved = load_motor_thermal_parameters(motor)  # the controller's file of the final structure
    assert saved.losses.k_h_w_per_hz == pytest.approx(rep["final"]["model"]["losses"]
                                                      ["k_h_w_per_hz"], rel=1e-12)
    assert main(["diagnose", "thermal", "--data", str(c), "--validate", str(v), "--config",
                 CONFIG, "--json", str(out), "--max-steps", "1", "--quiet",
                 "--save-params", str(tmp_path / "no" / "such" / "motor.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--save-params" in err, err
    lines = c.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([lines[0], lines[2], lines[1], *lines[3:]]) + "\n")
    code = main(["diagnose", "thermal", "--data", str(bad), "--validate", str(v), "--config",
                 CONFIG, "--json", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "time" in err, err


def _runtime_sensor_c(params_path: Path, data: ThermalData) -> FloatArray:
    """``MotorThermalModel`` loaded from a motor file, stepped over ``data`` (speed given, the
    ambient from the file): its sensor temperature per step, from all nodes at winding_c[0]."""
    model = MotorThermalModel(load_motor_thermal_parameters(params_path), STEP_S,
                              float(data.winding_c[0]))
    out = [model.sensor_temp_c]
    for i, n, tc in zip(data.i_rms_a[:-1], data.speed_rpm[:-1], data.coolant_c[:-1],
                        strict=True):
        model.step(float(i), float(tc), float(n))
        out.append(model.sensor_temp_c)
    return np.asarray(out)


def test_diagnosed_model_runs_in_the_controller(tmp_path: Path) -> None:
    """Hidden iron loss + ambient exchange: the structure fitted on CAL (the loop's fit), written
    into a motor parameter file and loaded as the runtime loads it, is stepped by
    ``MotorThermalModel`` over VAL and gives the diagnosis's own sensor temperature (one model,
    not two). Each effect alone makes VAL worse (the iron heat and the ambient cooling
    compensate; the loop finds them by its pair search), so the pair is fitted here directly,
    as the loop's refit would, from the loop's baseline."""
    setup, cal, val = thermal_pair(5, ("iron_loss", "ambient_exchange"), CONFIG,
                                   duration_s=1200.0)
    assert isinstance(val, ThermalData)
    problem = ThermalProblem(cal, val, setup)
    res = run_loop(problem, max_steps=1)
    fitted = problem.fit(("iron_loss", "ambient_exchange"), res.baseline)
    rmse = float(np.sqrt(np.mean(problem.residual(fitted) ** 2)))
    assert rmse <= 0.5 * res.baseline_stats.rmse, (res.baseline_stats.rmse, rmse)
    assert fitted.values["ambient_g_w_k"] == pytest.approx(8.0, rel=0.2)  # truth 8 W/K
    path = write_motor_file(problem, fitted, tmp_path / "emrax_diagnosed.toml")
    params = load_motor_thermal_parameters(path)
    export = problem.export(fitted)
    assert params.losses.k_h_w_per_hz == export["losses"]["k_h_w_per_hz"] > 0.0
    assert params.losses.ambient_conductance_w_k == export["ambient"]["conductance_w_k"]
    assert params.losses.ambient_temp_c == export["ambient"]["temp_c"]
    assert params.calibration.capacitance_scale == export["calibration"]["capacitance_scale"]
    ours = _runtime_sensor_c(path, val)
    ref = problem.simulate(fitted.effects, fitted.values, val)
    assert float(np.max(np.abs(ours - ref))) < 1e-9
    assert float(np.max(np.abs(ref - problem.model_val(res.final)))) > 1.0  # not copper-only


def test_motor_file_writer_handles_other_layouts(tmp_path: Path) -> None:
    """Spaced and indented table headers, a table and an array of tables after the rewritten
    ones, comments, and a file name outside ASCII: the written file loads, keeps the rest."""
    import dataclasses

    setup, cal, val = thermal_pair(1, ("iron_loss",), CONFIG, duration_s=600.0)
    text = Path(setup.params.source_path).read_text(encoding="utf-8")
    assert "\n[calibration]" in text
    text = text.replace("\n[calibration]", "\n  [ calibration ]  # spaced and indented", 1)
    text += "\n  [provenance.extra_notes]\nkept = 1\n\n[[provenance.extra_list]]\nname = \"a\"\n"
    motor = tmp_path / "motor_variant.toml"
    motor.write_text(text, encoding="utf-8")
    setup = dataclasses.replace(setup, params=load_motor_thermal_parameters(motor))
    cal = dataclasses.replace(cal, name=str(tmp_path / "cal_\u00e9\U0001F600.csv"))
    problem = ThermalProblem(cal, val, setup)
    fitted = problem.fit(("iron_loss",), problem.fit((), None))
    out = write_motor_file(problem, fitted, tmp_path / "diagnosed.toml")
    params = load_motor_thermal_parameters(out)
    assert params.losses.k_h_w_per_hz == pytest.approx(fitted.values["k_h_w_per_hz"])
    written = out.read_text(encoding="utf-8")
    assert "kept = 1" in written and "[[provenance.extra_list]]" in written
    assert "[ calibration ]" not in written and written.count("\n[calibration]") == 1


def test_loop_final_model_runs_in_the_controller(tmp_path: Path) -> None:
    """The loop's own final model (it names the hidden iron loss) through the same file."""
    setup, cal, val = thermal_pair(1, ("iron_loss",), CONFIG, duration_s=1200.0)
    assert isinstance(val, ThermalData)
    problem = ThermalProblem(cal, val, setup)
    res = run_loop(problem, max_steps=1)
    assert res.final.effects == ("iron_loss",)
    path = write_motor_file(problem, res.final, tmp_path / "emrax_diagnosed.toml")
    ours = _runtime_sensor_c(path, val)
    assert float(np.max(np.abs(ours - problem.model_val(res.final)))) < 1e-9
