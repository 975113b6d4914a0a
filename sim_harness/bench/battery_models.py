"""Step-time benchmarks of the battery models (called by the benchmark suite; prints with
``python -m sim_harness.bench.battery_models``). filterpy (which imports scipy) is imported lazily.

All figures are wall-clock microseconds on the machine running them; a synthetic drive-like
current profile (seeded) is used so runs are comparable.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.battery.ecm import EcmCell, simulate
from controller.battery.ekf import EkfSettings, SocEkf
from controller.battery.params import CellParameters, load_cell_parameters

DEFAULT_CELL_FILE = Path(__file__).resolve().parents[2] / "config" / "cells" / "molicel_p50b.json"
# Typical settings for the benchmark only (the runtime reads its own from config).
BENCH_SETTINGS = EkfSettings(
    soc_process_noise=1e-5,
    rc_process_noise_v=1e-4,
    voltage_noise_v=0.005,
    initial_soc_sigma=0.2,
    initial_rc_sigma_v=0.01,
)


def drive_profile(
    params: CellParameters, n: int, dt_s: float, seed: int = 0
) -> tuple[list[float], list[float], list[float]]:
    """Seeded drive-like cell current [A] (−1C…+3C steps of 0.5–20 s), temperature, time."""
    rng = np.random.default_rng(seed)
    q = float(params.capacity_ah.values.mean())
    current: list[float] = []
    while len(current) < n:
        level = float(rng.choice([0.0, rng.uniform(-1.0, 0.0), rng.uniform(0.2, 3.0)])) * q
        current.extend([level] * int(rng.integers(max(1, int(0.5 / dt_s)), int(20 / dt_s) + 1)))
    current = current[:n]
    temp = [float(x) for x in 25.0 + 5.0 * np.sin(np.arange(n) * dt_s / 600.0)]
    time_s = [k * dt_s for k in range(n)]
    return current, temp, time_s


def _stats(samples_ns: list[int]) -> tuple[float, float]:
    us = sorted(s / 1000.0 for s in samples_ns)
    return statistics.median(us), us[min(len(us) - 1, int(0.99 * len(us)))]


def _load(params: CellParameters | str | Path | None) -> CellParameters:
    if isinstance(params, CellParameters):
        return params
    return load_cell_parameters(DEFAULT_CELL_FILE if params is None else params)


def bench_ekf_step(
    n: int = 20000, params: CellParameters | str | Path | None = None, dt_s: float = 0.01
) -> dict[str, Any]:
    """Median/p99 µs per step of SocEkf vs filterpy's ExtendedKalmanFilter on the same model.

    Also reports the largest |SoC| difference between the two over the run.
    """
    from sim_harness.validate.filterpy_reference import FilterpySocEkf

    p = _load(params)
    current, temp, _ = drive_profile(p, n, dt_s)
    cell = EcmCell(p, 0.8)
    voltage = []
    for k in range(n):
        cell.step(current[k], temp[k], dt_s)
        voltage.append(cell.terminal_voltage(current[k], temp[k]))
    ours = SocEkf(p, BENCH_SETTINGS, 0.9)
    ref = FilterpySocEkf(p, BENCH_SETTINGS, 0.9)
    t_ours: list[int] = []
    t_ref: list[int] = []
    max_diff = 0.0
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        ours.step(current[k], voltage[k], temp[k], dt_s)
        t1 = clock()
        ref.step(current[k], voltage[k], temp[k], dt_s)
        t2 = clock()
        t_ours.append(t1 - t0)
        t_ref.append(t2 - t1)
        max_diff = max(max_diff, abs(ours.soc - ref.soc))
    om, op = _stats(t_ours)
    fm, fp = _stats(t_ref)
    return {
        "cell": p.name,
        "n_rc": p.n_rc,
        "n_steps": n,
        "socekf_median_us": om,
        "socekf_p99_us": op,
        "filterpy_median_us": fm,
        "filterpy_p99_us": fp,
        "speedup_median": fm / om,
        "max_soc_difference": max_diff,
    }


def bench_ecm_step(
    n: int = 20000, params: CellParameters | str | Path | None = None, dt_s: float = 0.01
) -> dict[str, Any]:
    """Median/p99 µs of EcmCell.step + terminal_voltage (one runtime tick)."""
    p = _load(params)
    current, temp, _ = drive_profile(p, n, dt_s)
    cell = EcmCell(p, 0.8)
    samples: list[int] = []
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        cell.step(current[k], temp[k], dt_s)
        cell.terminal_voltage(current[k], temp[k])
        samples.append(clock() - t0)
    med, p99 = _stats(samples)
    return {"cell": p.name, "n_rc": p.n_rc, "n_steps": n, "median_us": med, "p99_us": p99}


def bench_simulate(
    n_samples: int = 100_000,
    repeats: int = 10,
    params: CellParameters | str | Path | None = None,
    dt_s: float = 0.1,
) -> dict[str, Any]:
    """µs per sample of the vectorised simulate() on a 0.1 s record (median and best of repeats)."""
    p = _load(params)
    current, temp, time_s = drive_profile(p, n_samples, dt_s)
    t = np.asarray(time_s)
    i = np.asarray(current)
    temp_a = np.asarray(temp)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(p, t, i, temp_a, 0.9)
        runs.append(time.perf_counter() - t0)
    med = statistics.median(runs)
    return {
        "cell": p.name,
        "n_rc": p.n_rc,
        "n_samples": n_samples,
        "median_ms_per_call": med * 1e3,
        "us_per_sample": med / n_samples * 1e6,
        "best_us_per_sample": min(runs) / n_samples * 1e6,
    }


def main() -> None:
    """Print all benchmark figures (JSON lines) for both shipped a-priori cell files."""
    cells = DEFAULT_CELL_FILE.parent
    for name in ("molicel_p50b.json", "samsung_inr21700_50e.json"):
        p = load_cell_parameters(cells / name)
        print(json.dumps({"bench": "ecm_step", **bench_ecm_step(20000, p)}))
        print(json.dumps({"bench": "simulate", **bench_simulate(100_000, 10, p)}))
        print(json.dumps({"bench": "ekf_step", **bench_ekf_step(20000, p)}))


if __name__ == "__main__":
    main()
