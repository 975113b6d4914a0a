"""``validate battery`` as a library: run :func:`validate_record` over files (in worker processes)
and summarise the figures per ambient temperature. Used by the command and by ``powerctl report``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from controller.battery.ekf import EkfSettings
from sim_harness.validate.jobs import map_jobs
from sim_harness.validate.runner import ValidationOptions

#: One job: (parameter file, data file, EKF settings, validation options, data folder or None).
Job = tuple[str, str, dict[str, float], dict[str, Any], str | None]


def validate_one(job: Job) -> dict[str, Any]:
    """The JSON row of one data file (``FileResult.to_json`` plus ``extra.seconds``)."""
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.loaders import load_record
    from sim_harness.datasets.registry import load_registry
    from sim_harness.validate.runner import validate_record

    params_path, data_path, ekf, opts, data_dir = job
    params = load_cell_parameters(params_path)
    registry = None
    if data_dir is not None:
        registry = load_registry(data_dir)
    # the unit checks against the largest tabulated capacity (the most lenient)
    record = load_record(data_path, registry, capacity_ah=float(params.capacity_ah.values.max()))
    t0 = time.perf_counter()
    result = validate_record(params, record, EkfSettings(**ekf), ValidationOptions(**opts))
    row = result.to_json()
    row["extra"]["seconds"] = round(time.perf_counter() - t0, 2)
    row["_path"] = data_path
    return row


def validate_files(params_path: str | Path, files: Sequence[str | Path], settings: EkfSettings,
                   options: ValidationOptions, data_dir: str | Path | None,
                   n_workers: int) -> list[dict[str, Any]]:
    """One row per file (sorted warm to cold, then by name), in up to ``n_workers`` processes."""
    jobs: list[Job] = [(str(params_path), str(f), asdict(settings), asdict(options),
                        None if data_dir is None else str(data_dir)) for f in files]
    rows = map_jobs(validate_one, jobs, n_workers, "validate battery")
    rows.sort(key=lambda r: (-r["temperature_c"], r["file"]))
    return rows


def _stats(values: Sequence[Any]) -> dict[str, float | None]:
    import numpy as np

    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {"mean": None, "median": None, "max": None}
    return {"mean": round(float(np.mean(vals)), 3), "median": round(float(np.median(vals)), 3),
            "max": round(float(np.max(vals)), 3)}


def mark_seen(rows: Sequence[dict[str, Any]], provenance: dict[str, Any]) -> None:
    """Add ``seen_by_fit`` and ``seen_as`` ("fit", "chose" or None) to each row: the records the
    parameter file's provenance says it was fitted on or chose its effects on."""
    from sim_harness.validate.seen import seen_roles

    roles = seen_roles(provenance, [Path(r["_path"]) for r in rows])
    for row, role in zip(rows, roles, strict=True):
        row["seen_by_fit"] = role is not None
        row["seen_as"] = role


def _recovered(row: dict[str, Any], window_s: float) -> bool:
    """Whether both mid-record starts (+20 and −20 points) converged within ``window_s``."""
    minus = row["extra"]["ekf"].get("mid_minus", {}).get("convergence_s")
    return all(c is not None and c <= window_s for c in (row["convergence_s"], minus))


def _mid_mean(row: dict[str, Any], key: str) -> float | None:
    """Mean of ``key`` over the +20 and −20 mid-record starts (None when either lacks it)."""
    ekf = row["extra"]["ekf"]
    values = [ekf.get(label, {}).get(key) for label in ("mid_plus", "mid_minus")]
    if any(v is None for v in values):
        return None
    return 0.5 * (float(values[0]) + float(values[1]))


def summarize(rows: Sequence[dict[str, Any]], window_s: float = 300.0) -> list[dict[str, Any]]:
    """Mean, median and max of each figure per ambient temperature (warm to cold), over the
    records the parameter file has not seen (rows marked by :func:`mark_seen`);
    ``n_converged_in_window``: records whose mid-record starts from +20 and −20 points both
    converged within ``window_s`` [s]."""
    out = []
    for temp in sorted({r["temperature_c"] for r in rows}, reverse=True):
        at_temp = [r for r in rows if r["temperature_c"] == temp]
        group = [r for r in at_temp if not r.get("seen_by_fit")]
        out.append({
            "temperature_c": temp,
            "n_files": len(group),
            "n_seen_by_fit": len(at_temp) - len(group),
            "voltage_rmse_mv": _stats([r["voltage_rmse_mv"] for r in group]),
            "voltage_mae_mv": _stats([r["voltage_mae_mv"] for r in group]),
            "voltage_mae_pct_nominal": _stats(
                [r["extra"]["voltage_mae_pct_nominal"] for r in group]),
            "soc_rmse_pct": _stats([r["soc_rmse_pct"] for r in group]),
            "soc_max_pct": _stats([r["soc_max_pct"] for r in group]),
            "convergence_s": _stats([r["convergence_s"] for r in group]),
            # None when no EKF ran (open loop only: nothing to converge); a record too short
            # after the mid-record start is "not evaluable", not "not converged"
            "n_not_converged": (
                sum(1 for r in group if r["convergence_s"] is None
                    and r.get("convergence_evaluable") is not False)
                if any(r["soc_rmse_pct"] is not None for r in group) else None),
            "n_not_evaluable": sum(1 for r in group if r.get("convergence_evaluable") is False),
            "n_converged_in_window": (
                sum(1 for r in group if _recovered(r, window_s))
                if any(r["soc_rmse_pct"] is not None for r in group) else None),
            # mean over both mid-record starts of the share of samples with |error| ≤ 2σ
            "mid_within_2sigma_pct": _stats([_mid_mean(r, "within_2sigma_pct") for r in group]),
            "mid_within_2sigma_window_pct": _stats(
                [_mid_mean(r, "within_2sigma_window_pct") for r in group]),
            "model_error_correlation_s": _stats(
                [r["extra"].get("model_error_correlation_s") for r in group]),
        })
    return out
