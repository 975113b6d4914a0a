"""powerctl diagnose vehicle: hidden-effect recovery on synthetic trips, no false discovery, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.vehicle.params import load_vehicle_parameters
from sim_harness.diagnose.core import run_loop
from sim_harness.diagnose.synthetic import VEHICLE_HIDDEN, VEHICLE_TRUE, vehicle_trip
from sim_harness.diagnose.vehicle import CANDIDATES, VehicleProblem, VehicleRecord
from sim_harness.vehicle.quality import check_and_repair
from sim_harness.vehicle.signals import trip_signals
from sim_harness.vehicle.trip import Trip, write_generic_trip

DURATION_S = 1200.0


def _records(seed: int, hidden: tuple[str, ...]) -> tuple[VehicleRecord, VehicleRecord]:
    rng = np.random.default_rng(seed)
    out = []
    for name in ("cal", "val"):
        trip = vehicle_trip(rng, hidden, DURATION_S, name)
        check_and_repair(trip)
        out.append(VehicleRecord(trip, trip_signals(trip)))
    return out[0], out[1]


def _diagnose(seed: int, hidden: tuple[str, ...],
              max_steps: int = 3) -> tuple[list[str], float, float]:
    cal, val = _records(seed, hidden)
    res = run_loop(VehicleProblem([cal], [val], VEHICLE_TRUE["mass_kg"]), max_steps=max_steps)
    final = res.steps[-1].rmse_after if res.steps else res.baseline_stats.rmse
    return [s.effect for s in res.steps], res.baseline_stats.rmse, final


def test_vocabulary() -> None:
    assert set(CANDIDATES) == set(VEHICLE_HIDDEN) == {
        "road_grade", "auxiliary_load", "regen_efficiency", "speed_dependent_loss"}


@pytest.mark.parametrize("effect", sorted(VEHICLE_HIDDEN))
def test_names_the_hidden_effect_and_halves_speed_rmse(effect: str) -> None:
    found, before, after = _diagnose(3, (effect,), max_steps=1)
    assert found[:1] == [effect], found
    assert after <= 0.5 * before, (before, after)


def test_names_a_pair() -> None:
    hidden = ("road_grade", "auxiliary_load")
    found, before, after = _diagnose(4, hidden)
    assert set(found[:2]) == set(hidden), found
    assert after <= 0.5 * before


@pytest.mark.parametrize("seed", [5, 6])
def test_no_hidden_effect_no_discovery(seed: int) -> None:
    found, before, _ = _diagnose(seed, ())
    assert found == [], found
    assert before < 0.5


def _write(trip: Trip, path: Path) -> Path:
    write_generic_trip(trip, path)
    return path


def test_cli_contract_and_parameter_file(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    cal, val = _records(7, ("road_grade",))
    c = _write(cal.trip, tmp_path / "cal.csv")
    v = _write(val.trip, tmp_path / "val.csv")
    out, params = tmp_path / "out.json", tmp_path / "veh.json"
    code = main(["diagnose", "vehicle", "--data", str(c), "--validate", str(v), "--mass-kg",
                 str(VEHICLE_TRUE["mass_kg"]), "--json", str(out), "--save-params", str(params),
                 "--quiet"])
    assert code == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())
    assert {"model", "baseline", "steps", "final", "unexplained"} <= set(rep)
    assert rep["baseline"]["unit"] == "m/s"
    assert rep["steps"][0]["effect"] == "road_grade"
    assert "grade power" in rep["steps"][0]["evidence"]
    assert rep["steps"][0]["rmse_after"] < 0.5 * rep["steps"][0]["rmse_before"]
    assert load_vehicle_parameters(params).use_grade
    rows = rep["final"]["model"]["validation_trips"]
    assert abs(rows[0]["distance_error_pct"]) < 5.0


def test_cli_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cal, val = _records(8, ())
    v = _write(val.trip, tmp_path / "val.csv")
    cal.trip.current_a = cal.trip.current_a * 1000.0
    c = _write(cal.trip, tmp_path / "cal_ma.csv")
    code = main(["diagnose", "vehicle", "--data", str(c), "--validate", str(v), "--mass-kg",
                 "1500", "--json", str(tmp_path / "x.json"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "mA" in err, err
    lines = v.read_text().splitlines()
    (tmp_path / "nocol.csv").write_text(
        "\n".join(",".join(r.split(",")[:4]) for r in lines) + "\n")
    code = main(["diagnose", "vehicle", "--data", str(tmp_path / "nocol.csv"), "--validate",
                 str(v), "--mass-kg", "1500", "--json", str(tmp_path / "x.json"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "elevation_m" in err, err


def test_intervals_bracket_the_hidden_aux_load_and_score_trips(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The named auxiliary load carries its 95 % profile-likelihood interval (it holds the
    true 300 W and not 0), and an untouched score trip reports the baseline and the final model
    (JSON ``score``, the text report); a score trip that is also fitted on is refused."""
    cal, val = _records(21, ("auxiliary_load",))
    _, third = _records(22, ("auxiliary_load",))
    files = {name: _write(rec.trip, tmp_path / f"{name}.csv")
             for name, rec in (("cal", cal), ("val", val), ("score", third))}
    out = tmp_path / "out.json"
    common = ["diagnose", "vehicle", "--data", str(files["cal"]), "--validate",
              str(files["val"]), "--mass-kg", str(VEHICLE_TRUE["mass_kg"]), "--max-steps", "1",
              "--quiet", "--json", str(out)]
    assert main([*common, "--score", str(files["score"])]) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    rep = json.loads(out.read_text())
    step = rep["steps"][0]
    assert step["effect"] == "auxiliary_load"
    lo, hi = step["params_interval"]["aux_base_power_w"]
    truth = VEHICLE_HIDDEN["auxiliary_load"]["aux_base_power_w"]
    assert lo < step["params"]["aux_base_power_w"] < hi
    assert lo <= truth <= hi and lo > 0.0, (lo, hi)
    assert rep["final"]["params_interval"]["aux_base_power_w"] == [lo, hi]
    score = rep["score"]
    assert score["final"]["rmse"] < score["baseline"]["rmse"]
    assert score["baseline"]["rmse"] != rep["baseline"]["rmse"]
    assert "score records" in text and "95 % interval" in text
    assert main([*common, "--score", str(files["val"])]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--score" in err and "--data or --validate" in err
