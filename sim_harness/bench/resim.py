"""Re-simulation throughput: log-hours per wall-hour sequentially and on Dask with 1 and 2 workers,
the scaling efficiency, the per-log overhead of the engine, and the cost model of an archive.

Every run is ``run_resim`` (what ``powerctl resim`` does) on synthetic drive logs
(``sim_harness.synthetic``, cached in the work directory), the config against itself, into a
fresh output folder (nothing cached). Dask runs use a local cluster of worker processes
(``threads_per_worker=1``) with the scheduler in this process, sharing the cores; the cluster's
start-up and each worker's first imports are timed apart (a fixed cost per run, not per log).

- throughput: log time / wall time of the per-log phases of a run (hashing every log, then per
  log both replays, the comparison and writing its result), in log-hours per wall-hour; the rest
  of the run (loading the set-ups, the summary, report and plot) is ``fixed_s``, once per run;
- scaling efficiency at 2 workers: throughput(2) / (2 · throughput(1));
- per-log engine overhead: short logs (``overhead_log_s``) on Dask with 1 worker minus the same
  logs sequentially, per log;
- cost model: wall time = start-up + archive_h / (R₁ · N · e) + logs · overhead / N, with R₁ the
  one-worker throughput, e the measured efficiency at 2 workers (assumed to hold at N workers on
  N free cores; the record names the assumption) and start-up = cluster start + ``fixed_s``.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim_harness.bench.stats import median_of, summarize_runs
from sim_harness.bench.throughput import synthetic_log

#: The stated cost model: archive size, length of one log (a 30-minute session), worker counts.
COST_ARCHIVE_H = 10_000.0
COST_LOG_H = 0.5
COST_WORKERS = (1, 2, 8, 32, 128)


def _warm_worker() -> str:
    """Import what a job needs on a worker (its first imports are start-up, not per-log)."""
    from sim_harness.resim.identity import controller_version_id
    from sim_harness.resim.job import run_log  # noqa: F401

    return controller_version_id()


def _run(logs: list[Path], config: str, out: Path, engine: Any) -> dict[str, Any]:
    from sim_harness.resim.run import Request, run_resim

    request = Request(logs=[str(p) for p in logs], config=config, against=config, out=out)
    started = time.perf_counter()
    run = run_resim(request, engine)
    wall = time.perf_counter() - started
    t = run.timing
    failed = [r["reason"] for r in run.results if r["status"] != "ok"]
    if failed:
        raise RuntimeError(f"bench log failed: {failed[0]}")
    busy = sum(p["wall_s"] for p in t["per_log"] if p["wall_s"] is not None)
    cpu = sum(p["cpu_s"] for p in t["per_log"] if p["cpu_s"] is not None)
    per_log_phases = t["hash_wall_s"] + t["run_wall_s"]
    return {
        "wall_s": round(wall, 3),
        "log_time_s": t["log_time_run_s"],
        "log_hours_per_wall_hour": (round(t["log_time_run_s"] / per_log_phases, 2)
                                    if per_log_phases > 0 else None),
        "per_log_phases_s": round(per_log_phases, 3),
        "fixed_s": round(wall - per_log_phases, 3),
        "job_busy_s": round(busy, 3),
        "job_cpu_s": round(cpu, 3),
        "hash_wall_s": t["hash_wall_s"],
    }


def _start(out: dict[str, Any]) -> float:
    return median_of(out["dask2"]["cluster_start_s"]) or 0.0


def _median_fixed(runs: list[dict[str, Any]]) -> float:
    return median_of(summarize_runs([r["fixed_s"] for r in runs])) or 0.0


def _dask(workers: int) -> tuple[Any, float]:
    from sim_harness.resim.engine import DaskEngine

    started = time.perf_counter()
    engine = DaskEngine(workers=workers)
    engine.client.run(_warm_worker)
    return engine, time.perf_counter() - started


def cost_model(one_worker_lh_per_wh: float, efficiency: float, overhead_s: float,
               start_s: float, log_h: float, archive_h: float = COST_ARCHIVE_H,
               workers: tuple[int, ...] = COST_WORKERS) -> list[dict[str, float]]:
    """Wall and core hours of ``archive_h`` log-hours in logs of ``log_h`` on N workers."""
    rows = []
    n_logs = archive_h / log_h
    for n in workers:
        e = 1.0 if n == 1 else efficiency
        wall_h = (start_s / 3600.0 + archive_h / (one_worker_lh_per_wh * n * e)
                  + n_logs * overhead_s / n / 3600.0)
        rows.append({"workers": n, "wall_h": round(wall_h, 3), "core_h": round(wall_h * n, 2)})
    return rows


def bench_resim(config: str, work_dir: Path, n_logs: int = 8, log_s: float = 300.0,
                runs: int = 1, overhead_logs: int = 16, overhead_log_s: float = 2.0,
                progress: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """The figures of the module docstring over ``runs`` repeats (median, p99, max, min of each;
    the Dask figures ``None`` with a reason when Dask is not installed)."""
    logs = [synthetic_log(config, work_dir / "resim_logs", log_s, seed=i) for i in range(n_logs)]
    tiny = [synthetic_log(config, work_dir / "resim_logs", overhead_log_s, seed=100 + i)
            for i in range(overhead_logs)]
    from sim_harness.resim.engine import LocalEngine

    out: dict[str, Any] = {"logs": n_logs, "log_s": log_s, "runs": runs,
                           "overhead_logs": overhead_logs, "overhead_log_s": overhead_log_s}
    per_run: dict[str, list[dict[str, Any]]] = {"local": [], "local_tiny": [], "dask1": [],
                                                 "dask1_tiny": [], "dask2": []}
    start_s: dict[str, list[float]] = {"dask1": [], "dask2": []}
    try:
        import distributed  # noqa: F401
    except ImportError as exc:
        out["dask_reason"] = f"Dask distributed not installed ({exc})"
    with tempfile.TemporaryDirectory(prefix="powerctl-bench-resim-") as tmp:
        root = Path(tmp)
        # the engines interleaved run by run: a load that drifts over the section (a shared
        # machine) then biases none of them
        for r in range(runs):
            progress(f"bench: resim run {r + 1}/{runs}: sequential ({n_logs} logs x"
                     f" {log_s:.0f} s)")
            per_run["local"].append(_run(logs, config, root / f"local{r}", LocalEngine()))
            per_run["local_tiny"].append(_run(tiny, config, root / f"local_tiny{r}",
                                              LocalEngine()))
            if "dask_reason" in out:
                continue
            for workers in (1, 2):
                progress(f"bench: resim run {r + 1}/{runs}: Dask, {workers} worker(s)")
                engine, started = _dask(workers)
                start_s[f"dask{workers}"].append(started)
                try:
                    per_run[f"dask{workers}"].append(
                        _run(logs, config, root / f"dask{workers}_{r}", engine))
                    if workers == 1:
                        per_run["dask1_tiny"].append(
                            _run(tiny, config, root / f"dask_tiny{r}", engine))
                finally:
                    engine.close()
    for name in ("local", "dask1", "dask2"):
        if per_run[name]:
            out[name] = {
                "log_hours_per_wall_hour": summarize_runs(
                    [f["log_hours_per_wall_hour"] for f in per_run[name]]),
                # per log, what one job took on its worker: it grows when cores are not free
                "job_s_per_log": summarize_runs(
                    [f["job_busy_s"] / n_logs for f in per_run[name]]),
                # its CPU time: the same on every engine when the engine adds no work
                "job_cpu_s_per_log": summarize_runs(
                    [f["job_cpu_s"] / n_logs for f in per_run[name]]),
                "runs": per_run[name],
            }
            if start_s.get(name):
                out[name]["cluster_start_s"] = summarize_runs(start_s[name])
    if not per_run["dask2"]:
        out["scaling_efficiency_2"] = None
        return out
    eff = [b["log_hours_per_wall_hour"] / (2.0 * a["log_hours_per_wall_hour"])
           for a, b in zip(per_run["dask1"], per_run["dask2"], strict=True)]
    overhead = [(d["wall_s"] - loc["wall_s"]) / overhead_logs
                for loc, d in zip(per_run["local_tiny"], per_run["dask1_tiny"], strict=True)]
    out["scaling_efficiency_2"] = summarize_runs(eff)
    out["overhead_per_log_s"] = summarize_runs(overhead)
    out["overhead_runs"] = {"local_s": [f["wall_s"] for f in per_run["local_tiny"]],
                            "dask1_s": [f["wall_s"] for f in per_run["dask1_tiny"]]}
    r1 = median_of(out["dask1"]["log_hours_per_wall_hour"]) or 0.0
    e = median_of(out["scaling_efficiency_2"]) or 0.0
    o = max(median_of(out["overhead_per_log_s"]) or 0.0, 0.0)
    if r1 > 0 and e > 0:
        out["cost_model"] = {
            "archive_h": COST_ARCHIVE_H,
            "log_h": COST_LOG_H,
            "one_worker_log_h_per_wall_h": r1,
            "efficiency": e,
            "overhead_per_log_s": o,
            "start_s": _start(out) + _median_fixed(per_run["dask2"]),
            "formula": "wall_h = start_s/3600 + archive_h / (R1 * N * e) + n_logs * overhead_s"
                       " / N / 3600 (e = the 2-worker efficiency for N >= 2, assumed to hold"
                       " with one free core per worker)",
            "rows": cost_model(r1, e, o, _start(out) + _median_fixed(per_run["dask2"]),
                               COST_LOG_H),
        }
    return out
