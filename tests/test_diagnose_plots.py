"""Diagnose plots: every regressor axis has a unit, titles name the model each step starts from
(not the baseline's description), validation records are separated, and the PNGs are written."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_harness.diagnose.battery import BatteryProblem
from sim_harness.diagnose.core import run_loop
from sim_harness.diagnose.plots import (
    REGRESSOR_UNITS,
    model_kind,
    residual_plots,
    step_title,
    validation_segments,
)
from sim_harness.diagnose.synthetic import (
    CAPACITY_AH,
    VEHICLE_TRUE,
    battery_pair,
    ocv_table,
    thermal_pair,
    vehicle_trip,
)
from sim_harness.diagnose.thermal import ThermalProblem
from sim_harness.diagnose.vehicle import VehicleProblem, VehicleRecord
from sim_harness.vehicle.quality import check_and_repair
from sim_harness.vehicle.signals import trip_signals

CONFIG = str(Path(__file__).resolve().parents[1] / "config" / "et17.toml")


def _battery() -> BatteryProblem:
    soc, ocv = ocv_table()
    pairs = [battery_pair(seed=s, hidden=("charge_direction_resistance",), duration_s=500.0)
             for s in (3, 4)]
    return BatteryProblem([p.cal for p in pairs], [p.val for p in pairs], soc, ocv, CAPACITY_AH)


def _vehicle() -> VehicleProblem:
    rng = np.random.default_rng(2)
    recs = []
    for name in ("cal", "val_a", "val_b"):
        trip = vehicle_trip(rng, ("road_grade",), 900.0, name)
        check_and_repair(trip)
        recs.append(VehicleRecord(trip, trip_signals(trip)))
    return VehicleProblem([recs[0]], recs[1:], VEHICLE_TRUE["mass_kg"])


def test_every_regressor_has_a_unit() -> None:
    setup, cal, val = thermal_pair(1, (), CONFIG, duration_s=300.0)
    thermal = ThermalProblem(cal, val, setup)
    problems: tuple[Any, ...] = (_battery(), _vehicle(), thermal)
    for problem in problems:
        fitted = problem.fit((), None)
        missing = set(problem.regressors(fitted)) - set(REGRESSOR_UNITS)
        assert not missing, (type(problem).__name__, missing)


def test_titles_name_the_model_the_step_starts_from() -> None:
    vehicle = _vehicle()
    kind = model_kind(vehicle)
    assert kind == "vehicle longitudinal model"
    second = step_title(kind, 2, ["road_grade"], "auxiliary_load", "auxiliary power P_aux")
    assert "baseline + road_grade" in second and "adding auxiliary_load" in second
    assert "flat road" not in second and "seed" not in second
    assert "no effect added" in step_title(kind, 1, [], None, "v")


@pytest.mark.parametrize("make", [_battery, _vehicle])
def test_validation_records_are_segmented_as_the_residual(make: object) -> None:
    problem = make()  # type: ignore[operator]
    fitted = problem.fit((), None)
    segments = validation_segments(problem)
    assert len(segments) == 2
    assert sum(n for _, n in segments) == problem.residual(fitted).size


def test_residual_plots_are_written(tmp_path: Path) -> None:
    problem = _battery()
    result = run_loop(problem, max_steps=1)
    paths = residual_plots(problem, result, tmp_path / "plots")
    assert paths and all(Path(p).stat().st_size > 5_000 for p in paths)
    assert Path(paths[0]).name.startswith("step1_") or Path(paths[0]).name == \
        "baseline_residual.png"
