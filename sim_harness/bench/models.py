"""Model-level benchmarks: the EKF against filterpy, the motor thermal step, one limit computation.

Each runs ``runs`` times; per-call figures pool every sample, ratios are one value per run (both
sides measured in the same run, interleaved call by call where the underlying bench does so).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

import can

from controller.config.loader import load_settings
from controller.limits.calculator import PredictiveLimitCalculator
from controller.limits.reasons import Reason
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.bench.loop_body import tick_frames, tick_time_s
from sim_harness.bench.stats import summarize_runs, summarize_us


def _gc_off(fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        return fn()
    finally:
        if was:
            gc.enable()


def bench_ekf(config: str, runs: int = 5, steps: int = 5000) -> dict[str, Any]:
    """``SocEkf.step`` vs filterpy's ``ExtendedKalmanFilter`` on the same model (same run).

    ``ekf_over_filterpy`` = our median step time / filterpy's, one value per run (< 1: faster).
    """
    from sim_harness.bench.battery_models import bench_ekf_step

    settings = load_settings(config)
    cell_file = settings.resolve(settings.battery.cell_params)
    results = [_gc_off(lambda: bench_ekf_step(steps, cell_file)) for _ in range(runs)]
    return {
        "ekf_step_us": summarize_runs([r["socekf_median_us"] for r in results]),
        "filterpy_step_us": summarize_runs([r["filterpy_median_us"] for r in results]),
        "ekf_over_filterpy": summarize_runs(
            [r["socekf_median_us"] / r["filterpy_median_us"] for r in results]),
        "ekf_p99_us": summarize_runs([r["socekf_p99_us"] for r in results]),
        "filterpy_p99_us": summarize_runs([r["filterpy_p99_us"] for r in results]),
        "max_soc_difference": max(r["max_soc_difference"] for r in results),
        "cell": results[0]["cell"],
        "n_rc": results[0]["n_rc"],
        "steps_per_run": steps,
        "runs": runs,
    }


def bench_thermal(runs: int = 3, samples: int = 500, predictor_calls: int = 1000
                  ) -> dict[str, Any]:
    """Thermal step of both motors (pair fast path and two single models) and the predictor."""
    from sim_harness.bench import thermal_models as tb

    steps = [_gc_off(lambda: tb.bench_thermal_step(samples)) for _ in range(runs)]
    out: dict[str, Any] = {
        "pair_step_us": summarize_runs([r["pair_median_us"] for r in steps]),
        "two_models_step_us": summarize_runs([r["two_models_median_us"] for r in steps]),
        "nodes_per_motor": steps[0]["nodes_per_motor"],
        "runs": runs,
        "samples_per_run": samples,
    }
    predictor = getattr(tb, "bench_predictor", None)
    if predictor is not None:
        preds = [_gc_off(lambda: predictor(predictor_calls)) for _ in range(runs)]
        out["max_current_us"] = summarize_runs([r["max_current_median_us"] for r in preds])
        out["max_current_p99_us"] = summarize_runs([r["max_current_p99_us"] for r in preds])
        out["temps_at_horizon_us"] = summarize_runs(
            [r["temps_at_horizon_median_us"] for r in preds])
        out["predictor_table_build_ms"] = preds[0]["table_build_ms"]
        out["predictor_worst_fast_vs_exact_a"] = max(r["worst_fast_vs_exact_a"] for r in preds)
    else:
        out["max_current_us"] = None
        out["max_current_us_reason"] = "sim_harness.bench.thermal_models has no bench_predictor"
    return out


def bench_limits(config: str, runs: int = 3, duration_s: float = 30.0,
                 ticks: list[list[can.Message]] | None = None) -> dict[str, Any]:
    """One full ``PredictiveLimitCalculator.compute`` on realistic pack and motor inputs.

    A controller runs the synthetic drive; after each of its ticks a second calculator (its own
    slew and hysteresis state) computes from the controller's very inputs. Per-tick calls (published
    horizon only) and estimator-rate calls (every horizon and the thermal predictor) are reported
    apart; ticks before the estimator is ready (safe values) are left out.
    """
    settings = load_settings(config)
    db = load_settings_dbc(settings)
    if ticks is None:
        ticks = tick_frames(settings, duration_s, seed=2)
    every = max(1, round(settings.loop.estimator_period_s / settings.loop.period_s))
    period = settings.loop.period_s
    fast_ns: list[int] = []
    slow_ns: list[int] = []
    run_medians: list[float] = []
    clock = time.perf_counter_ns
    was = gc.isenabled()
    try:
        for _ in range(runs):
            controller = Controller(settings, db)
            calc = PredictiveLimitCalculator(settings, controller.cell)
            pack, motors = controller.pack_inputs, controller.motor_inputs
            run_fast: list[int] = []
            gc.collect()
            gc.disable()
            for k, tick in enumerate(ticks):
                t = tick_time_s(ticks, settings, k)
                for m in tick:
                    controller.receive(m, t)
                controller.step(t)
                slow = k % every == 0
                a = clock()
                calc.compute(pack, motors, period, slow)
                b = clock()
                if pack.fault is not Reason.NONE or pack.soc != pack.soc:
                    continue
                (slow_ns if slow else run_fast).append(b - a)
            if was:
                gc.enable()
            fast_ns.extend(run_fast)
            run_medians.append(summarize_us(run_fast)["median"])
    finally:
        if was:
            gc.enable()
    return {
        "compute_us": summarize_us(fast_ns),
        "compute_median_by_run_us": summarize_runs(run_medians),
        "compute_all_horizons_us": summarize_us(slow_ns),
        "horizons_s": list(settings.limits.horizons_s),
        "published_horizon_s": settings.limits.published_horizon_s,
        "target_median_us": 20.0,
        "runs": runs,
    }
