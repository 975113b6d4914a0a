"""The demo's plots agree with its summary: limits.png draws exactly the spans whose total is the
summary's time_limited_s (every cause, regeneration included), lap marks sit at the lap
crossings, the average power and speed are the ones `powerctl margin` computes on the same run,
and the winding-estimate offset is explained from the sim config. Accounting, not pixels."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from controller.cli import main
from controller.config.settings import Settings
from sim_harness.sim.command import run_endurance
from sim_harness.sim.config import SimSettings
from sim_harness.sim.limited import CutRecord, limited_spans, time_limited_s
from sim_harness.sim.outputs import lap_marks, shade_causes, write_plots
from sim_harness.sim.powertrain import CUT_NONE, CUT_REGEN, cut_name
from sim_harness.sim.run import COLUMNS, RunOptions, RunResult, run_closed_loop
from sim_harness.sim.thermal_offset import (
    offset_at_hottest,
    thermal_offset_note,
)
from tests.conftest import CONFIG_ET17 as CONFIG
from tests.sim_fixtures import SIM_CONFIG


@pytest.fixture(scope="module")
def two_laps(settings: Settings, sim: SimSettings) -> RunResult:
    """Two race laps from a standing start, a signal row every tick."""
    quick = dataclasses.replace(sim, scenario=dataclasses.replace(sim.scenario, check_laps=0))
    return run_closed_loop(settings, quick, None,
                           RunOptions(laps=2, progress=False, csv_every_n_ticks=1))


def _col(rows: list[tuple[float, ...]], name: str) -> list[float]:
    i = COLUMNS.index(name)
    return [r[i] for r in rows]


def test_spans_sum_to_the_summary_and_to_a_per_tick_count(two_laps: RunResult,
                                                          settings: Any) -> None:
    summary = two_laps.summary["time_limited_s"]
    assert summary, "a two-lap run is cut by something (regeneration, hardware limits)"
    assert any(k.startswith("REGEN_") for k in summary), summary
    totals = time_limited_s(two_laps.limited)
    assert {k: round(v, 3) for k, v in totals.items()} == summary
    # independent count: the per-tick cut column of the signal table (a row every tick)
    period = settings.loop.period_s
    per_tick: dict[str, float] = {}
    for code in _col(two_laps.rows, "cut"):
        if int(code) != CUT_NONE:
            name = cut_name(int(code))
            per_tick[name] = per_tick.get(name, 0.0) + period
    assert per_tick.keys() == summary.keys()
    for k, v in per_tick.items():
        assert v == pytest.approx(summary[k], abs=1e-6), k


def test_limits_plot_shades_exactly_the_summary(two_laps: RunResult) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    causes = sorted({s.cause for s in two_laps.limited})
    fig, ax = plt.subplots()
    try:
        drawn = shade_causes(ax, two_laps.limited, causes, {c: "C0" for c in causes})
    finally:
        plt.close(fig)
    summary = two_laps.summary["time_limited_s"]
    assert drawn.keys() == summary.keys()
    for k, v in drawn.items():
        assert v == pytest.approx(summary[k], abs=2e-3), k


def test_write_plots_writes_every_png(
        two_laps: RunResult, sim: SimSettings, tmp_path: Path) -> None:
    paths = write_plots(tmp_path, two_laps.rows, two_laps.limited, thermal_offset_note(sim))
    assert sorted(p.name for p in paths) == ["limits.png", "power.png", "soc.png", "speed.png",
                                             "temperatures.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_lap_marks_at_the_lap_crossings(two_laps: RunResult, sim: SimSettings) -> None:
    marks = lap_marks(_col_array(two_laps, "t_s"), _col_array(two_laps, "lap"))
    assert [n for _, n in marks] == [1, 2]
    laps = two_laps.summary["lap_times_s"]
    hold = sim.scenario.start_hold_s
    assert marks[0][0] == pytest.approx(hold + laps[0], abs=0.02)
    assert marks[1][0] == pytest.approx(hold + laps[0] + laps[1], abs=0.02)


def _col_array(run: RunResult, name: str) -> Any:
    import numpy as np

    return np.asarray(_col(run.rows, name))


def test_cut_record_run_length_accounting() -> None:
    rec = CutRecord()
    codes = [CUT_NONE, 3, 3, CUT_NONE, CUT_REGEN + 3, CUT_REGEN + 3, 3]
    for k, c in enumerate(codes):
        rec.note(k, c)
    spans = limited_spans(rec, len(codes), 0.5)
    assert [(s.start_s, s.end_s) for s in spans] == [(0.5, 1.5), (2.0, 3.0), (3.0, 3.5)]
    name = cut_name(3)
    assert time_limited_s(spans) == {name: 1.5, "REGEN_" + name: 1.0}
    untouched = CutRecord()
    for k in range(5):
        untouched.note(k, CUT_NONE)
    assert limited_spans(untouched, 5, 0.5) == [] and time_limited_s([]) == {}


def test_summary_averages_are_margins(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    summary = run_endurance(CONFIG, SIM_CONFIG, out, laps=2, plots=False, progress=False)
    assert summary["check_lap_times_s"] and len(summary["lap_times_s"]) == 1
    study = tmp_path / "margin.json"
    assert main(["margin", "--config", str(CONFIG), "--log", str(out), "--json",
                 str(study)]) == 0
    assert "driver change and standstills" in capsys.readouterr().out
    record = json.loads(study.read_text())["record"]
    assert record["avg_battery_power_kw"] == pytest.approx(
        summary["average_battery_power_kw"], abs=1e-3)
    assert record["avg_speed_kmh"] == pytest.approx(summary["average_speed_kmh"], abs=1e-3)
    assert record["endurance_time_s"] == pytest.approx(summary["race_window_time_s"], abs=1e-3)
    # the race window leaves the system-check lap out: the race lap is faster than the average
    # over the whole run would say
    whole_run_kmh = summary["distance_km"] / (summary["total_time_s"] / 3600.0)
    assert summary["average_speed_kmh"] > whole_run_kmh + 1.0


def test_offset_note_names_the_truth_motor_differences(sim: SimSettings) -> None:
    note = thermal_offset_note(sim)
    assert "iron loss" in note and "Quilici et al. (2026)" in note
    matched = dataclasses.replace(
        sim, powertrain=dataclasses.replace(sim.powertrain, iron_loss_w_per_krpm2=0.0),
        motor_thermal=dataclasses.replace(sim.motor_thermal, convection_scale=1.0,
                                          contact_scale=1.0, capacitance_scale=1.0))
    assert "no model error" in thermal_offset_note(matched)


def test_estimate_runs_cold_because_of_the_truth_motor_differences(
        settings: Settings, sim: SimSettings) -> None:
    """The offset is the planted model error: with the truth motor equal to the controller's
    model it (nearly) vanishes. 400 s from a race start is enough to warm the windings."""
    quick = dataclasses.replace(sim, scenario=dataclasses.replace(sim.scenario, check_laps=0))
    matched = dataclasses.replace(
        quick, powertrain=dataclasses.replace(quick.powertrain, iron_loss_w_per_krpm2=0.0),
        motor_thermal=dataclasses.replace(quick.motor_thermal, convection_scale=1.0,
                                          contact_scale=1.0, capacitance_scale=1.0))
    quick_400s = RunOptions(duration_s=400.0, progress=False)
    _, _, planted = offset_at_hottest(run_closed_loop(settings, quick, None, quick_400s).rows)
    _, _, none = offset_at_hottest(run_closed_loop(settings, matched, None, quick_400s).rows)
    assert planted > 3.0
    assert abs(none) < 1.5
