"""Performance regression tests: generous bounds that a loaded 2-core VM cannot trip by chance.

The performance budgets (control step median ≤ 60 µs, step ≤ 2.5 × decode floor, limit computation
≤ 20 µs, replay ≥ 200× and closed-loop simulation ≥ 100× real time) are what ``powerctl bench``
prints and judges. These tests only catch regressions: ratios measured in the same process where
possible (step / cantools floor, ours / filterpy), medians over many samples, gc disabled while
measuring, and bounds several times the figures measured at the time of writing (see
docs/performance.md), widened further when ``CI`` is set.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from controller._compiled import hot_path_is_compiled
from tests.conftest import CONFIG_ET17, REPO

#: Extra slack on a CI runner (unknown machine, possibly shared).
CI_FACTOR = 1.5 if os.environ.get("CI") else 1.0

#: The suite runs on both builds (``make test``): the compiled hot path (``make compile``, what the
#: benchmark reports) and its Python source (``POWERCTL_PURE_PYTHON=1``). Each has its own bounds.
COMPILED = hot_path_is_compiled()

# Figures when written (2 AMD EPYC cores, quiet: docs/performance.md). Compiled: step median
# 15 µs, step/floor 1.6-1.7, limits ≈ 3 µs. Python source: step median 45-49 µs, step/floor
# 4.7-4.9 (real AR23 bus 1.5), limits 11.4 µs; EKF/filterpy 0.12, decode/floor ≈ 0.7 (0.45
# compiled), replay of the endurance log 119-148× end to end, closed-loop sim 89× (source). The
# 2026-12-12 morning figures at load 4-10 were 72-78 µs and 7.3-7.8: the bounds keep that margin.
if COMPILED:
    STEP_MEDIAN_MAX_US = 60.0 * CI_FACTOR       # the 60 µs budget; today ≈ 15
    STEP_OVER_FLOOR_MAX = 5.0 * CI_FACTOR       # 2 × the 2.5 budget; today ≈ 1.65
    LIMITS_MEDIAN_MAX_US = 20.0 * CI_FACTOR     # the 20 µs target; today ≈ 3
else:
    STEP_MEDIAN_MAX_US = 120.0 * CI_FACTOR      # 2 × the 60 µs budget; today ≈ 47
    STEP_OVER_FLOOR_MAX = 10.0 * CI_FACTOR      # budget 2.5; today ≈ 4.8 (≈ 6.5 at load 4)
    LIMITS_MEDIAN_MAX_US = 40.0 * CI_FACTOR     # 2 × the 20 µs target; today ≈ 11.4
DECODE_OVER_FLOOR_MAX = 2.5 * CI_FACTOR         # our mapped-signal decode vs cantools (≈ 0.7)
EKF_OVER_FILTERPY_MAX = 0.5 * CI_FACTOR         # ours must stay well ahead of filterpy (0.12)
REPLAY_X_MIN = 20.0 / CI_FACTOR                 # budget 200×; a 30 s synthetic log, see the test
SIM_X_MIN = 8.0 / CI_FACTOR                     # budget 100×; a 30 s run (start-up dominates)


@pytest.fixture(scope="module")
def control_step() -> dict[str, Any]:
    from sim_harness.bench.loop_body import bench_control_step

    return bench_control_step(str(CONFIG_ET17), duration_s=10.0, repeats=3)


def test_control_step_median(control_step: dict[str, Any]) -> None:
    step = control_step["control_step_median_by_run_us"]
    assert step["n"] == 3
    # the best run's median: a burst of load during one run must not fail the test
    assert step["min"] < STEP_MEDIAN_MAX_US, control_step["control_step_us"]


def test_step_over_decode_floor(control_step: dict[str, Any]) -> None:
    ratio = control_step["step_over_floor"]
    assert ratio["min"] > 1.0  # the step includes the decode: it cannot beat the floor
    assert ratio["min"] < STEP_OVER_FLOOR_MAX, ratio


def test_our_decode_against_cantools(control_step: dict[str, Any]) -> None:
    ours = control_step["stages_us"]["decode"]["median"]
    floor = control_step["decode_floor_us"]["median"]
    assert ours / floor < DECODE_OVER_FLOOR_MAX, (ours, floor)


def test_stage_breakdown_adds_up(control_step: dict[str, Any]) -> None:
    stages = control_step["stages_us"]
    assert set(stages) == {"decode", "battery", "motors", "limits", "encode", "send"}
    total = sum(s["median"] for s in stages.values())
    step = control_step["control_step_us"]["median"]
    # medians do not add exactly; the stages cover the step within a loose margin
    assert 0.5 * step < total < 1.5 * step, (total, step)
    assert control_step["frames_per_tick"] > 5.0  # BMS pack state + 2 × 2 inverter frames


def test_limit_computation_median() -> None:
    from sim_harness.bench.models import bench_limits

    r = bench_limits(str(CONFIG_ET17), runs=2, duration_s=10.0)
    assert r["compute_us"]["n"] > 1000
    assert r["compute_median_by_run_us"]["min"] < LIMITS_MEDIAN_MAX_US, r["compute_us"]


def test_ekf_faster_than_filterpy() -> None:
    from sim_harness.bench.models import bench_ekf

    r = bench_ekf(str(CONFIG_ET17), runs=2, steps=2000)
    assert r["max_soc_difference"] < 1e-6  # same model: the comparison is like for like
    assert r["ekf_over_filterpy"]["min"] < EKF_OVER_FILTERPY_MAX, r["ekf_over_filterpy"]


def test_replay_throughput(tmp_path: Path) -> None:
    from sim_harness.bench.throughput import bench_replay, synthetic_log

    log = synthetic_log(str(CONFIG_ET17), tmp_path, 30.0)
    r = bench_replay(str(CONFIG_ET17), log, runs=2)
    assert r["frames_in"] > 15000 and r["frames_out"] > 3000
    assert r["replay_x_realtime"]["max"] > REPLAY_X_MIN, r["replay_x_realtime"]
    assert r["in_memory_x_realtime"]["max"] >= r["replay_x_realtime"]["min"] * 0.8


def test_closed_loop_simulation_speed(tmp_path: Path) -> None:
    from sim_harness.bench.throughput import simulator_available

    missing = simulator_available()
    if missing:
        pytest.skip(missing)
    from controller.cli import main

    out = tmp_path / "sim"
    code = main(["sim", "endurance", "--config", str(CONFIG_ET17), "--out", str(out),
                 "--duration", "30", "--no-plots", "--quiet"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sim_speed_x_realtime"] > SIM_X_MIN, summary["sim_speed_x_realtime"]


def test_real_trace_control_step() -> None:
    """The step on a real recorded bus (Align AR23): its frames, the DBC floor, the ratio."""
    from sim_harness.bench.loop_body import bench_control_step_real_trace

    r = bench_control_step_real_trace(REPO, repeats=2, duration_s=10.0)
    if "skipped" in r:
        pytest.skip(r["skipped"])
    assert r["floor_frames"] == "dbc"
    assert r["frames_per_tick"] > 8.0  # ≈ 11.5 frames per 10 ms on that car
    assert r["mapped_frames_per_tick"] + r["unmapped_frames_per_tick"] == pytest.approx(
        r["frames_per_tick"])
    assert 0.0 < r["floor_frames_per_tick"] <= r["frames_per_tick"]
    assert 0.3 < r["step_over_floor"]["min"] < STEP_OVER_FLOOR_MAX, r["step_over_floor"]


def test_suite_record_has_the_required_figures(tmp_path: Path) -> None:
    """The JSON record: headline figures with median/p99/max, machine, load, versions; skipped
    sections give None with a reason."""
    from sim_harness.bench.suite import run_suite, table_lines

    r = run_suite(str(CONFIG_ET17), quick=True, work_dir=tmp_path,
                  skip=("control_step_real_trace", "limits", "thermal", "ecm", "closed_loop",
                        "replay", "lateness"))
    for name in ("control_step_us", "decode_floor_us", "step_over_floor", "ekf_over_filterpy"):
        assert {"median", "p99", "max"} <= set(r[name]), name
    for name in ("ecm_over_pybamm", "replay_x_realtime", "sim_x_realtime"):
        assert r[name] is None and "skipped" in r[f"{name}_reason"]
    m = r["machine"]
    assert m["cores"] >= 1 and m["cpu_model"]
    assert len(m["load_average_start"]) == 3 and len(m["load_average_end"]) == 3
    for pkg in ("python", "numpy", "cantools", "python-can", "filterpy"):
        assert r["versions"][pkg], pkg
    assert r["budgets"]["control_step_us"]["budget"] == 60.0
    # start-up: `powerctl run` seen from this process on the zenoh bus (reported, not asserted)
    assert {"median", "p99", "max"} <= set(r["first_frame_s"]), r.get("first_frame_s_reason")
    assert r["sections"]["startup"]["offline_modules"] == []
    assert r["budgets"]["first_frame_s"]["budget"] == 0.5
    json.dumps(r)  # serialisable as written
    text = "\n".join(table_lines(r))
    assert "control step" in text and "load average" in text and "first PowerLimits" in text


def test_ecm_comparison_degrades_without_pybamm(tmp_path: Path) -> None:
    from sim_harness.bench.ecm_pybamm import run_ecm_vs_pybamm

    try:
        import pybamm  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("pybamm is importable here: the degraded path cannot be exercised")
    fig, reason = run_ecm_vs_pybamm(runs=1, bench_python=tmp_path / "no-such-python")
    assert fig is None
    assert reason is not None and "pybamm" in reason


@pytest.mark.slow
def test_ecm_against_pybamm_in_bench_venv() -> None:
    """With the benchmark venv present: ours is faster and the voltages agree within 2 mV."""
    from sim_harness.bench.ecm_pybamm import BENCH_PYTHON, run_ecm_vs_pybamm

    if not BENCH_PYTHON.is_file():
        pytest.skip(f"no benchmark venv at {BENCH_PYTHON} (python3 -m venv .venv-bench &&"
                    " .venv-bench/bin/pip install -e . pybamm)")
    fig, reason = run_ecm_vs_pybamm(runs=1, duration_s=600.0)
    assert fig is not None, reason
    assert fig["ecm_over_pybamm"]["median"] < 1.0
    assert fig["voltage_rms_diff_mv"] < 2.0 and fig["voltage_max_abs_diff_mv"] < 10.0


def test_lateness_histogram_bins() -> None:
    from sim_harness.bench.lateness import histogram

    h = histogram([0.05, 0.15, 3.0, 60.0, 7.0])
    counts = {(b["lo_ms"], b["hi_ms"]): b["count"] for b in h}
    assert counts[(0.0, 0.1)] == 1 and counts[(0.1, 0.2)] == 1
    assert counts[(2.0, 5.0)] == 1 and counts[(5.0, 10.0)] == 1 and counts[(50.0, None)] == 1
    assert sum(counts.values()) == 5


def test_lateness_runs_briefly() -> None:
    from sim_harness.bench.lateness import bench_lateness

    r = bench_lateness(str(CONFIG_ET17), wall_s=0.5)
    assert r["ticks"] >= 10  # reported, not asserted: only that the loop ran at its rate
    assert sum(b["count"] for b in r["histogram_ms"]) == r["ticks"]


def test_bench_command_rejects_a_missing_config(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from controller.cli import main

    code = main(["bench", "--config", str(tmp_path / "nope.toml"), "--quick"])
    assert code == 2
    err = capsys.readouterr().err
    assert "nope.toml" in err and len(err.strip().splitlines()) == 1
