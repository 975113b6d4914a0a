"""Cost of the end-of-discharge effects (surface concentration with and without its temperature
law, current lag, charge ramp).

Two figures, each measured against the same model without the effects in the same run,
interleaved run by run (a shared machine's load changes between runs, not within one):

* ``ekf``: µs per ``SocEkf.step`` of each shipped cell file as it is and with each effect on
  (``VARIANTS``), on the same drive-like 0.1 s record; the difference to the plain file is the
  cost of the effect per EKF step;
* ``control_step``: the whole control step (``loop_body.bench_control_step``) with the
  configured cell file as it is and with every effect on; ``all_over_plain`` per run.

The sizes (``EFFECT_SIZES``, like a 25 °C Panasonic 18650PF fit) do not change the cost: each
effect's arithmetic is the same whatever its size.
"""

from __future__ import annotations

import gc
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from controller.battery.ecm import EcmCell
from controller.battery.ekf import SocEkf
from controller.battery.extensions import CellExtensions
from controller.battery.params import CellParameters, load_cell_parameters
from controller.config.loader import load_settings
from sim_harness.bench.battery_models import BENCH_SETTINGS, drive_profile
from sim_harness.bench.loop_body import bench_control_step, tick_frames
from sim_harness.bench.stats import median_of, summarize_runs, summarize_us

EFFECT_SIZES: dict[str, dict[str, float]] = {
    "surface_concentration": {"surface_drop_s": 180.0, "surface_tau_s": 35.0},
    # the same state with its Arrhenius law (the drive profile's temperature moves every step,
    # so the factor is recomputed every step: the worst case)
    "surface_activation": {"surface_drop_s": 180.0, "surface_tau_s": 35.0,
                           "surface_activation_k": 3000.0},
    "current_lag": {"current_lag_s": 0.11},
    "charge_ramp": {"charge_r0_ratio_empty": 0.35, "charge_r0_ramp_soc": 0.2},
}
VARIANTS: tuple[str, ...] = ("plain", *EFFECT_SIZES, "all")
#: The shipped cell files timed besides the configured one (the generic EKF path).
EXTRA_CELLS = ("panasonic_18650pf_diagnosed.json",)
_CELLS_DIR = Path(__file__).resolve().parents[2] / "config" / "cells"


def with_effects(params: CellParameters, variant: str) -> CellParameters:
    """``params`` with the variant's effects on (``plain``: as it is; ``all``: every one)."""
    if variant == "plain":
        return params
    keys: dict[str, Any] = {}
    for name, sizes in EFFECT_SIZES.items():
        if variant in (name, "all"):
            keys.update(sizes)
    return replace(params, extensions=replace(params.extensions or CellExtensions(), **keys))


def _ekf_step_ns(params: CellParameters, inputs: list[tuple[float, float, float]]) -> list[int]:
    """ns per ``SocEkf.step`` over ``inputs`` (0.1 s steps), garbage collector off."""
    ekf = SocEkf(params, BENCH_SETTINGS, 0.9)
    step = ekf.step
    clock = time.perf_counter_ns
    out: list[int] = []
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for i, v, temp in inputs:
            a = clock()
            step(i, v, temp, 0.1)
            out.append(clock() - a)
    finally:
        if was:
            gc.enable()
    return out


def _record(params: CellParameters, steps: int) -> list[tuple[float, float, float]]:
    """(current [A], voltage [V], temperature [°C]) of the plain model on a drive profile."""
    current, temp, _ = drive_profile(params, steps, 0.1)
    cell = EcmCell(params, 0.8)
    out = []
    for i, t in zip(current, temp, strict=True):
        cell.step(i, t, 0.1)
        out.append((i, cell.terminal_voltage(i, t), t))
    return out


def bench_ekf_effects(cell_files: list[Path], runs: int, steps: int) -> dict[str, Any]:
    """Per cell file: µs per EKF step of every variant (median of the per-run medians), and
    per effect the extra µs over the plain file (per run)."""
    out: dict[str, Any] = {}
    for path in cell_files:
        base = load_cell_parameters(path)
        models = {v: with_effects(base, v) for v in VARIANTS}
        inputs = _record(base, steps)
        medians: dict[str, list[float]] = {v: [] for v in VARIANTS}
        for _ in range(runs):
            for v in VARIANTS:
                medians[v].append(summarize_us(_ekf_step_ns(models[v], inputs))["median"])
        out[path.name] = {
            "n_rc": base.n_rc,
            "step_us": {v: summarize_runs(medians[v]) for v in VARIANTS},
            "extra_us": {v: summarize_runs([a - b for a, b in
                                            zip(medians[v], medians["plain"], strict=True)])
                         for v in VARIANTS if v != "plain"},
        }
    return out


def bench_control_step_effects(config: str, duration_s: float, runs: int) -> dict[str, Any]:
    """The control step with the configured cell file as it is and with every effect on,
    alternating run by run over the same ticks; ``all_over_plain`` one ratio per run."""
    settings = load_settings(config)
    base = load_cell_parameters(settings.resolve(settings.battery.cell_params))
    ticks = tick_frames(settings, duration_s)
    plain: list[float] = []
    full: list[float] = []
    for _ in range(runs):
        for cell, into in ((base, plain), (with_effects(base, "all"), full)):
            res = bench_control_step(config, duration_s, 1, ticks=ticks, cell=cell)
            into.append(median_of(res["control_step_us"]) or float("nan"))
    return {
        "cell": base.name,
        "plain_us": summarize_runs(plain),
        "all_effects_us": summarize_runs(full),
        "all_over_plain": summarize_runs([a / b for a, b in zip(full, plain, strict=True)]),
    }


def bench_end_of_discharge(config: str, runs: int, ekf_steps: int,
                           control_step_s: float) -> dict[str, Any]:
    """Both figures (module docstring) for the configured cell file and ``EXTRA_CELLS``."""
    settings = load_settings(config)
    configured = Path(settings.resolve(settings.battery.cell_params))
    files = [configured, *(_CELLS_DIR / n for n in EXTRA_CELLS if n != configured.name)]
    return {"ekf": bench_ekf_effects(files, runs, ekf_steps),
            "control_step": bench_control_step_effects(config, control_step_s, runs)}


def table_rows(sec: dict[str, Any]) -> list[tuple[str, Any, str]]:
    """(label, figure, unit) rows of the benchmark table."""
    rows: list[tuple[str, Any, str]] = []
    cs = sec.get("control_step") or {}
    if cs:
        rows.append((f"control step, end-of-discharge effects on / off ({cs.get('cell')},"
                     " per run)", cs.get("all_over_plain"), "×"))
    for name, fig in (sec.get("ekf") or {}).items():
        rows.append((f"EKF step, {name} as shipped", fig["step_us"].get("plain"), "µs"))
        for v, extra in fig["extra_us"].items():
            rows.append((f"  + {v.replace('_', ' ')} (extra per step, per run)", extra, "µs"))
    return rows
