"""``validate limits`` as a library: the windows of each record (in worker processes) and the
score tables per file and per ambient temperature. Used by the command and by ``powerctl report``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sim_harness.validate.jobs import map_jobs
from sim_harness.validate.limits import LimitsOptions, RecordWindows, pooled, scores

#: One job: (cell parameter file, vehicle config, data file, options, data folder or None).
Job = tuple[str, str, str, dict[str, Any], str | None]


def windows_of(job: Job) -> RecordWindows:
    """The horizon windows of one record (see :func:`record_windows`)."""
    from controller.battery.params import load_cell_parameters
    from controller.config.loader import load_settings
    from sim_harness.datasets.loaders import load_record
    from sim_harness.datasets.registry import load_registry
    from sim_harness.validate.limits import record_windows

    params_path, config_path, data_path, opts, data_dir = job
    registry = load_registry(data_dir) if data_dir is not None else None
    record = load_record(data_path, registry)
    return record_windows(
        load_cell_parameters(params_path), load_settings(config_path), record,
        LimitsOptions(**opts),
    )


def record_windows_of(params_path: str | Path, config_path: str | Path,
                      files: Sequence[str | Path], options: LimitsOptions,
                      data_dir: str | Path | None, n_workers: int) -> list[RecordWindows]:
    """The windows of every file, in the order given, in up to ``n_workers`` processes."""
    jobs: list[Job] = [(str(params_path), str(config_path), str(f), asdict(options),
                        None if data_dir is None else str(data_dir)) for f in files]
    return map_jobs(windows_of, jobs, n_workers, "validate limits")


def score_tables(records: Sequence[RecordWindows], horizons: Sequence[float], k: float,
                 low_soc: float) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(per-file rows, per-temperature summary) of :func:`scores`, warm to cold."""
    ordered = sorted(records, key=lambda r: (-r.temperature_c, r.file))
    rows = [
        {
            "file": r.file,
            "temperature_c": r.temperature_c,
            "horizons": {f"{h:g}": scores(r.horizons[h], k, low_soc) for h in horizons},
        }
        for r in ordered
    ]
    summary = []
    for temp in sorted({r.temperature_c for r in records}, reverse=True):
        group = [r for r in records if r.temperature_c == temp]
        summary.append({
            "temperature_c": temp,
            "n_files": len(group),
            "horizons": {
                f"{h:g}": scores(pooled([r.horizons[h] for r in group]), k, low_soc)
                for h in horizons
            },
        })
    return rows, summary
