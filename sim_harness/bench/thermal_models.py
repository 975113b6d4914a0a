"""Benchmarks (not timed tests): the per-tick thermal step for both motors, and the predictor.

``python -m sim_harness.bench.thermal_models [PARAMS.toml] [--speed RPM]`` prints both (default: the
shipped EMRAX file; ``--speed`` passes a motor speed to every step and prediction, which matters for
a file with losses beyond copper — see docs/thermal.md "Losses beyond copper").
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

from controller.thermal.model import MotorThermalModel, MotorThermalPair
from controller.thermal.params import load_motor_thermal_parameters
from controller.thermal.predictor import (
    max_constant_current_a,
    predictor_for,
    prepare_horizons,
    temps_at_horizon,
)

DEFAULT_PARAMS = Path(__file__).resolve().parents[2] / "config" / "motors" / "emrax188hv.toml"


def bench_thermal_step(
    n: int = 2000,
    params_path: str | Path = DEFAULT_PARAMS,
    dt_s: float = 0.01,
    batch: int = 50,
    speed_rpm: float | None = None,
) -> dict[str, float]:
    """Time ``n`` samples of ``batch`` ticks each; per-tick figures in µs for BOTH motors.

    Returns the median and 90th percentile of (a) the pair fast path (one generated call) and
    (b) two separate ``MotorThermalModel.step`` calls, plus the node count per motor.
    ``speed_rpm``: None = the 2-argument call; else ``step(i, coolant, speed_rpm)``.
    """
    params = load_motor_thermal_parameters(params_path)
    rl = MotorThermalModel(params, dt_s, 25.0)
    rr = MotorThermalModel(params, dt_s, 25.0)
    pair = MotorThermalPair(rl, rr)
    pair_us: list[float] = []
    two_us: list[float] = []
    perf = time.perf_counter_ns
    for k in range(n):
        i_a = 80.0 + (k % 7)
        i_b = 75.0 + (k % 5)
        if speed_rpm is None:
            t0 = perf()
            for _ in range(batch):
                pair.step(i_a, 30.0, i_b, 31.0)
            t1 = perf()
            for _ in range(batch):
                rl.step(i_a, 30.0)
                rr.step(i_b, 31.0)
            t2 = perf()
        else:
            n_a, n_b = speed_rpm, speed_rpm + 10.0
            t0 = perf()
            for _ in range(batch):
                pair.step(i_a, 30.0, i_b, 31.0, n_a, n_b)
            t1 = perf()
            for _ in range(batch):
                rl.step(i_a, 30.0, n_a)
                rr.step(i_b, 31.0, n_b)
            t2 = perf()
        pair_us.append((t1 - t0) / batch / 1e3)
        two_us.append((t2 - t1) / batch / 1e3)

    def p90(values: list[float]) -> float:
        return statistics.quantiles(values, n=10)[-1]

    return {
        "samples": float(n),
        "batch": float(batch),
        "nodes_per_motor": float(rl.network.n_nodes),
        "copper_only": float(rl.copper_only),
        "pair_median_us": statistics.median(pair_us),
        "pair_p90_us": p90(pair_us),
        "two_models_median_us": statistics.median(two_us),
        "two_models_p90_us": p90(two_us),
    }


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def bench_predictor(
    n: int = 2000,
    params_path: str | Path = DEFAULT_PARAMS,
    horizon_s: float = 30.0,
    t_max_c: float = 100.0,
    n_states: int = 200,
    speed_rpm: float = 0.0,
) -> dict[str, float]:
    """Time ``n`` calls each of ``max_constant_current_a`` and ``temps_at_horizon`` [µs per call].

    The states cycle through ``n_states`` snapshots of a model driven by a varying load, the coolant
    through 25-45 °C. Also reports the table build time and the worst difference of the fast limit
    from the exact root find over the states (in A and as the exact peak temperature [K] above
    ``t_max_c`` when a non-zero fast answer is held). ``speed_rpm`` is held in every step and
    prediction.
    """
    params = load_motor_thermal_parameters(params_path)
    model = MotorThermalModel(params, 0.1, 30.0)
    states: list[tuple[float, ...]] = []
    for k in range(n_states * 20):
        model.step(40.0 + 100.0 * ((k // 97) % 2) + 0.2 * (k % 13), 30.0, speed_rpm)
        if k % 20 == 19:
            states.append(model.temps_c)
    perf = time.perf_counter_ns
    t0 = perf()
    prepare_horizons(model, (horizon_s,))
    build_ms = (perf() - t0) / 1e6
    coolants = [25.0 + 20.0 * (k % 11) / 10.0 for k in range(n_states)]
    limit_us: list[float] = []
    horizon_us: list[float] = []
    for k in range(n):
        model.x = states[k % n_states]
        coolant = coolants[k % n_states]
        t0 = perf()
        i_max = max_constant_current_a(model, coolant, horizon_s, t_max_c, speed_rpm=speed_rpm)
        t1 = perf()
        temps_at_horizon(model, i_max, coolant, horizon_s, speed_rpm)
        t2 = perf()
        limit_us.append((t1 - t0) / 1e3)
        horizon_us.append((t2 - t1) / 1e3)
    pred = predictor_for(model.network)
    worst_a = 0.0
    worst_k = -1e9
    for k in range(0, n_states, 5):
        x, coolant = states[k], coolants[k]
        fast = pred.max_constant_current_a(x, coolant, horizon_s, t_max_c, speed_rpm=speed_rpm)
        exact = pred.max_constant_current_exact_a(
            x, coolant, horizon_s, t_max_c, speed_rpm=speed_rpm
        )
        worst_a = max(worst_a, abs(fast - exact))
        if fast > 0.0:  # (0 A: the state is already too hot, nothing to hold)
            peak = pred.peak_over_horizon_c(x, fast, coolant, horizon_s, speed_rpm)
            worst_k = max(worst_k, peak - t_max_c)
    return {
        "samples": float(n),
        "speed_rpm": speed_rpm,
        "horizon_s": horizon_s,
        "table_points": float(pred.table(horizon_s).n_points),
        "table_build_ms": build_ms,
        "max_current_median_us": statistics.median(limit_us),
        "max_current_p99_us": _percentile(limit_us, 0.99),
        "temps_at_horizon_median_us": statistics.median(horizon_us),
        "temps_at_horizon_p99_us": _percentile(horizon_us, 0.99),
        "worst_fast_vs_exact_a": worst_a,
        "worst_peak_above_t_max_k": worst_k,
    }


def main(argv: list[str]) -> None:
    """``[PARAMS.toml] [--speed RPM]``: print the step and predictor benchmarks."""
    args = list(argv)
    speed: float | None = None
    if "--speed" in args:
        k = args.index("--speed")
        speed = float(args[k + 1])
        del args[k : k + 2]
    path = args[0] if args else DEFAULT_PARAMS
    print(f"parameters: {path}; speed: {'2-argument step' if speed is None else f'{speed:g} rpm'}")
    for key, value in bench_thermal_step(params_path=path, speed_rpm=speed).items():
        print(f"{key}: {value:.3f}")
    for key, value in bench_predictor(params_path=path, speed_rpm=speed or 0.0).items():
        print(f"{key}: {value:.3f}")


if __name__ == "__main__":  # pragma: no cover - manual benchmark entry
    main(sys.argv[1:])
