"""A re-simulation run: list the logs, hash them, skip what is cached, run the rest, aggregate.

The output folder::

    manifest.json    the run's identity (controller, both set-ups with their files) and every log:
                     sha256, cache key, status, result and outputs files
    summary.json     every signal aggregated over the logs, the failed logs, the gate's verdict
    report.md        the same for people, with differences.png
    results/KEY.json one log's comparison (the cache: a rerun skips a log whose key is here)
    outputs/KEY.zip  the config side's published signals on that log (what --reference reads)
    timing.json      run times, engine, workers and hosts (not a result: everything else is
                     byte-identical on every engine)

Results are written as each log finishes, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import datetime as _dt
import glob
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.config.loader import load_settings
from controller.errors import InputError
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.progress import items
from sim_harness.replay.readers import PYTHON_CAN_SUFFIXES
from sim_harness.resim.engine import Engine
from sim_harness.resim.gate import Condition, parse_condition, violations
from sim_harness.resim.identity import (
    RESULT_FORMAT,
    SetupIdentity,
    cache_key,
    controller_version,
    controller_version_id,
    setup_identity,
)
from sim_harness.resim.job import (
    Job,
    Outcome,
    ReferenceRef,
    SetupRef,
    failed_result,
    hash_log,
    one_line,
    run_log,
)
from sim_harness.resim.report import PLOT_FILE, plot_differences, report_lines, summarize
from sim_harness.resim.signals import metric_names, published_signals

MANIFEST_FORMAT = "powerctl.resim.manifest/1"


@dataclass(frozen=True)
class Request:
    """What to re-simulate (the command line, parsed)."""

    logs: Sequence[str]
    config: str
    out: Path
    against: str | None = None
    reference: str | None = None
    fail_if: Sequence[str] = ()


@dataclass
class RunResult:
    """What a run produced: results in log order, the summary, timing, and the exit code."""

    results: list[dict[str, Any]]
    summary: dict[str, Any]
    timing: dict[str, Any]
    exit_code: int
    cached: int = 0
    lines: list[str] = field(default_factory=list)


def collect_logs(specs: Sequence[str]) -> list[str]:
    """Log paths of ``--logs``: files, globs (``**`` recursive) and directories (every file with a
    log suffix below it), sorted and without repeats. Nothing found is a one-line InputError."""
    found: set[str] = set()
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            matches = [str(q) for q in p.rglob("*")
                       if q.is_file() and q.suffix.lower() in PYTHON_CAN_SUFFIXES]
            if not matches:
                raise InputError(f"--logs {spec}: no log files in this directory (expected"
                                 f" {', '.join(PYTHON_CAN_SUFFIXES)})")
        elif glob.has_magic(spec):
            matches = [m for m in glob.glob(spec, recursive=True) if not Path(m).is_dir()]
            if not matches:
                raise InputError(f"--logs {spec!r}: no file matches")
        elif p.exists():
            matches = [spec]
        else:
            raise InputError(f"--logs {spec}: no such file or directory")
        found.update(matches)
    return sorted(found)


def _write(path: Path, data: bytes | str) -> None:
    """Write atomically: a reader never sees a half-written file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    if isinstance(data, str):
        tmp.write_text(data, encoding="utf-8")
    else:
        tmp.write_bytes(data)
    os.replace(tmp, path)


def dump_json(obj: Any) -> str:
    """The JSON text of every file of the run (sorted keys: the same content, the same bytes)."""
    return json.dumps(obj, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def _load_setup(config: str, option: str) -> tuple[SetupIdentity, dict[str, tuple[str, ...]]]:
    """Validate a set-up by building its controller; its identity and signals' metric names."""
    if not Path(config).is_file():
        raise InputError(f"{option} {config}: config file not found (expected a vehicle TOML"
                         " config)")
    settings = load_settings(config)
    controller = Controller(settings, load_settings_dbc(settings))
    metrics = {s.key: metric_names(s.unit, bool(s.choices))
               for s in published_signals(controller)}
    return setup_identity(config, settings), metrics


@dataclass(frozen=True)
class Reference:
    """An earlier run's output folder: its manifest and its logs by sha256."""

    folder: str
    manifest: dict[str, Any]
    by_sha: dict[str, dict[str, Any]]


def load_reference(folder: str) -> Reference:
    """Read ``--reference DIR`` (the ``--out`` of an earlier run); one-line errors."""
    path = Path(folder) / "manifest.json"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"--reference {folder}: no manifest.json (expected the --out folder of"
                         " an earlier powerctl resim run)") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"--reference {folder}: manifest.json unreadable ({one_line(exc)})"
                         ) from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise InputError(f"--reference {folder}: manifest.json is not a {MANIFEST_FORMAT}"
                         " manifest")
    by_sha: dict[str, dict[str, Any]] = {}
    for entry in manifest.get("logs", []):
        sha = entry.get("log_sha256")
        if sha and (sha not in by_sha or entry.get("status") == "ok"):
            by_sha[sha] = entry
    return Reference(folder, manifest, by_sha)


def _cached(out: Path, key: str) -> dict[str, Any] | None:
    """A finished result of ``key`` in ``out`` (with its outputs file), or None."""
    try:
        result = json.loads((out / "results" / f"{key}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if (not isinstance(result, dict) or result.get("format") != RESULT_FORMAT
            or result.get("key") != key or result.get("status") != "ok"
            or not (out / "outputs" / f"{key}.zip").is_file()):
        return None
    return result


def _progress_line(result: dict[str, Any], cached: bool = False) -> str:
    if result["status"] != "ok":
        return f"{result['log']}: FAILED: {result['reason']}"
    n = sum(1 for m in result["signals"].values() if m.get("ticks_differ"))
    what = "identical" if result["identical"] else f"{n} signals differ"
    return f"{result['log']}: {what}{' (cached)' if cached else ''}"


@dataclass
class _Plan:
    """A checked request: its logs, both set-ups and the gate (what the phases of a run share)."""

    request: Request
    logs: list[str]
    config_id: SetupIdentity
    baseline_header: dict[str, Any]
    reference: Reference | None
    conditions: list[Condition]
    version: dict[str, Any]
    vid: str


def _plan(request: Request) -> _Plan:
    """Check the request (one-line InputErrors) and create the output folder."""
    if (request.against is None) == (request.reference is None):
        raise InputError("give exactly one of --against CONFIG and --reference DIR")
    logs = collect_logs(request.logs)
    config_id, metrics = _load_setup(request.config, "--config")
    reference: Reference | None = None
    if request.against is not None:
        baseline_id, more = _load_setup(request.against, "--against")
        for key, names in more.items():
            metrics.setdefault(key, names)
        baseline_header: dict[str, Any] = baseline_id.as_json()
    else:
        assert request.reference is not None
        reference = load_reference(request.reference)
        if Path(request.reference).resolve() == request.out.resolve():
            raise InputError(f"--reference {request.reference}: is the --out folder itself")
        ref_config = reference.manifest.get("config", {})
        baseline_header = {"reference": request.reference, "config": ref_config.get("config"),
                           "fingerprint": ref_config.get("fingerprint", ""),
                           "controller_id": reference.manifest.get("controller_id")}
    conditions: list[Condition] = [parse_condition(c, metrics) for c in request.fail_if]
    plan = _Plan(request, logs, config_id, baseline_header, reference, conditions,
                 controller_version(), controller_version_id())
    try:
        (request.out / "results").mkdir(parents=True, exist_ok=True)
        (request.out / "outputs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {request.out}: cannot create the folder ({exc.strerror})"
                         ) from None
    return plan


def _hash_logs(logs: list[str], engine: Engine) -> tuple[list[str | None], list[str | None]]:
    """Every log's sha256, hashed where it is read (on the workers), or why it could not be."""
    shas: list[str | None] = [None] * len(logs)
    reasons: list[str | None] = [None] * len(logs)
    with items(len(logs), desc="hashing logs", unit="log") as done:
        def hashed(i: int, value: tuple[str | None, str | None] | BaseException) -> None:
            if isinstance(value, BaseException):
                reasons[i] = f"cannot hash the log ({one_line(value)})"
            else:
                shas[i], reasons[i] = value
            done("")

        engine.map(hash_log, [os.path.abspath(p) for p in logs], hashed)
    return shas, reasons


def _baseline(plan: _Plan, log: str, sha: str
              ) -> tuple[SetupRef | ReferenceRef, str] | dict[str, Any]:
    """The log's baseline and cache key, or its failed result (not in the reference run)."""
    fingerprint = plan.config_id.fingerprint
    if plan.reference is None:
        assert plan.request.against is not None
        setup = SetupRef(os.path.abspath(plan.request.against), plan.baseline_header["fingerprint"])
        return setup, cache_key(sha, fingerprint, {"against": setup.fingerprint}, plan.vid)
    entry = plan.reference.by_sha.get(sha)
    if entry is None or entry.get("status") != "ok":
        why = ("no log with this content in the reference run" if entry is None else
               f"it failed in the reference run ({entry.get('reason')})")
        return failed_result(log, sha, None, f"{log}: {why}")
    ref = ReferenceRef(os.path.abspath(Path(plan.reference.folder) / entry["outputs"]),
                       entry["outputs_sha256"])
    return ref, cache_key(sha, fingerprint, {"reference_outputs": ref.sha256}, plan.vid)


def _jobs(plan: _Plan, shas: list[str | None], reasons: list[str | None]
          ) -> tuple[list[dict[str, Any] | None], list[tuple[int, Job]]]:
    """Results known already (failed or cached), and the jobs left with their log indices."""
    results: list[dict[str, Any] | None] = [None] * len(plan.logs)
    jobs: list[tuple[int, Job]] = []
    config_ref = SetupRef(os.path.abspath(plan.request.config), plan.config_id.fingerprint)
    for i, log in enumerate(plan.logs):
        sha = shas[i]
        if sha is None:
            results[i] = failed_result(log, None, None, f"{log}: {reasons[i]}")
            continue
        baseline = _baseline(plan, log, sha)
        if isinstance(baseline, dict):
            results[i] = baseline
            continue
        ref, key = baseline
        hit = _cached(plan.request.out, key)
        if hit is not None and hit.get("log") == log:
            results[i] = hit
        else:
            jobs.append((i, Job(log, os.path.abspath(log), sha, key, config_ref, ref, plan.vid)))
    return results, jobs


def _run_jobs(out: Path, engine: Engine, jobs: list[tuple[int, Job]],
              results: list[dict[str, Any] | None]) -> list[dict[str, Any]]:
    """Run the jobs, writing each result into ``results`` and ``out`` as it arrives; per-log
    timing."""
    per_log: list[dict[str, Any]] = []
    with items(len(jobs), desc="re-simulating", unit="log") as done:
        def finished(j: int, value: Outcome | BaseException) -> None:
            i, job = jobs[j]
            if isinstance(value, BaseException):
                result = failed_result(job.log, job.log_sha256, job.key,
                                       f"{job.log}: the job failed ({type(value).__name__}:"
                                       f" {one_line(value)})")
                per_log.append({"log": job.log, "wall_s": None, "cpu_s": None, "host": None,
                                "worker": None})
            else:
                result = value.result
                if result["status"] == "ok" and value.outputs is not None:
                    _write(out / "outputs" / f"{job.key}.zip", value.outputs)
                    _write(out / "results" / f"{job.key}.json", dump_json(result))
                per_log.append({"log": job.log, "wall_s": round(value.wall_s, 3),
                                "cpu_s": round(value.cpu_s, 3), "host": value.host,
                                "worker": value.worker})
            results[i] = result
            done(_progress_line(result))

        engine.map(run_log, [job for _, job in jobs], finished)
    return per_log


def _write_summary(plan: _Plan, final: list[dict[str, Any]]
                   ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Write the manifest, summary, report and plot; the summary and the gate's verdict."""
    out = plan.request.out
    gate = _gate(plan.conditions, final) if plan.conditions else None
    header = {"config": plan.config_id.as_json(), "baseline": plan.baseline_header,
              "controller": plan.version, "controller_id": plan.vid}
    manifest = {"format": MANIFEST_FORMAT, **header, "logs": [_manifest_entry(r) for r in final]}
    summary = summarize(final, header, gate)
    _write(out / "manifest.json", dump_json(manifest))
    _write(out / "summary.json", dump_json(summary))
    _write(out / "report.md", "\n".join(report_lines(summary, final)).rstrip() + "\n")
    plot_differences(summary, out / PLOT_FILE)
    return summary, gate


def run_resim(request: Request, engine: Engine) -> RunResult:
    """Run a re-simulation on ``engine`` and write the output folder (module docstring)."""
    started_utc = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    t_start = time.perf_counter()
    plan = _plan(request)
    t_hash = time.perf_counter()
    shas, reasons = _hash_logs(plan.logs, engine)
    hash_wall_s = time.perf_counter() - t_hash
    results, jobs = _jobs(plan, shas, reasons)
    cached = sum(1 for r in results if r is not None and r["status"] == "ok")
    t_run = time.perf_counter()
    per_log = _run_jobs(request.out, engine, jobs, results)
    run_wall_s = time.perf_counter() - t_run
    final = [r for r in results if r is not None]
    summary, gate = _write_summary(plan, final)
    wall_s = time.perf_counter() - t_start
    run_log_s = sum(r.get("duration_s", 0.0) for r in final if r["status"] == "ok"
                    and any(p["log"] == r["log"] for p in per_log))
    timing = {
        **engine.describe(),
        "started_utc": started_utc,
        "wall_s": round(wall_s, 3),
        "hash_wall_s": round(hash_wall_s, 3),
        "run_wall_s": round(run_wall_s, 3),
        "logs_run": len(jobs),
        "logs_cached": cached,
        "log_time_run_s": round(run_log_s, 3),
        "log_hours_per_wall_hour": round(run_log_s / run_wall_s, 2) if run_wall_s > 0 else None,
        "per_log": sorted(per_log, key=lambda p: p["log"]),
    }
    _write(request.out / "timing.json", dump_json(timing))
    failed_gate = gate is not None and not gate["passed"]
    return RunResult(final, summary, timing, 1 if failed_gate else 0, cached)


def _manifest_entry(result: dict[str, Any]) -> dict[str, Any]:
    entry = {"log": result["log"], "log_sha256": result.get("log_sha256"),
             "key": result.get("key"), "status": result["status"]}
    if result["status"] == "ok":
        entry.update({"result": f"results/{result['key']}.json",
                      "outputs": f"outputs/{result['key']}.zip",
                      "outputs_sha256": result["config"]["outputs_sha256"]})
    else:
        entry["reason"] = result["reason"]
    return entry


def _gate(conditions: Sequence[Condition], results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The verdict: a condition holding on a log, or a log that could not be evaluated, fails."""
    found: list[dict[str, Any]] = []
    unevaluated = []
    for r in results:
        if r["status"] != "ok":
            unevaluated.append({"log": r["log"], "reason": r["reason"]})
            continue
        found += [{"log": r["log"], **v} for v in violations(conditions, r)]
    return {"conditions": [c.text for c in conditions], "passed": not found and not unevaluated,
            "violations": found, "unevaluated": unevaluated}

