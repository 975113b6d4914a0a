"""One log's re-simulation: what runs on a worker (in process or on a Dask worker).

Everything a job needs travels by path: the log, the config files and, with ``--reference``, the
reference run's outputs file. A worker checks that it sees what the client saw (the same log
sha256, the same set-up fingerprints, the same controller version) before it computes anything.
A log that fails (unreadable, corrupt, empty) comes back as a failed result with a one-line
reason; it never raises.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cantools.database.can import Database

from controller.config.loader import load_settings
from controller.config.settings import Settings
from controller.errors import DataError, InputError
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.datasets.registry import sha256_of
from sim_harness.replay.engine import LimitSummary, replay_stepped
from sim_harness.replay.readers import read_frames
from sim_harness.resim.compare import compare_runs
from sim_harness.resim.identity import RESULT_FORMAT, controller_version_id, setup_identity
from sim_harness.resim.outputs import OutputCapture, RunOutputs
from sim_harness.resim.signals import published_signals


@dataclass(frozen=True)
class SetupRef:
    """A vehicle config to run: its path (as the workers open it) and its fingerprint."""

    path: str
    fingerprint: str


@dataclass(frozen=True)
class ReferenceRef:
    """The outputs of an earlier run to compare against: path and content hash."""

    path: str
    sha256: str


@dataclass(frozen=True)
class Job:
    """One log to re-simulate."""

    #: The log as listed (what results name it by) and as the worker opens it.
    log: str
    log_path: str
    log_sha256: str
    key: str
    config: SetupRef
    baseline: SetupRef | ReferenceRef
    controller_id: str


@dataclass
class Outcome:
    """What a job returns: the result (status ok or failed), the config side's outputs file, and
    where and how long it ran (kept apart from the result)."""

    result: dict[str, Any]
    outputs: bytes | None
    wall_s: float
    #: CPU time of the job's process [s] (below wall_s when the core is shared).
    cpu_s: float = 0.0
    host: str = field(default_factory=socket.gethostname)
    worker: str = ""


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type name when it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def hash_log(path: str) -> tuple[str | None, str | None]:
    """(sha256, None) of a log, or (None, the one-line reason it cannot be read)."""
    try:
        return sha256_of(Path(path)), None
    except IsADirectoryError:
        return None, "is a directory, not a log file"
    except FileNotFoundError:
        return None, "log file not found"
    except OSError as exc:
        return None, f"cannot read the log ({exc.strerror or one_line(exc)})"


#: Loaded set-ups of this process by (path, fingerprint): a worker parses each config and its
#: DBC files once, not once per log.
_SETUPS: dict[tuple[str, str], tuple[Settings, Database]] = {}


def load_setup(ref: SetupRef) -> tuple[Settings, Database]:
    """Settings and DBC of ``ref``; a config whose files hash differently here is an error."""
    settings = load_settings(ref.path)
    seen = setup_identity(ref.path, settings).fingerprint
    if seen != ref.fingerprint:
        raise DataError(f"{ref.path}: this worker sees other set-up files than the client"
                        f" (fingerprint {seen[:12]}, expected {ref.fingerprint[:12]})")
    hit = _SETUPS.get((ref.path, seen))
    if hit is None:
        hit = _SETUPS[(ref.path, seen)] = (settings, load_settings_dbc(settings))
    return hit


def replay_setup(ref: SetupRef, log_path: str) -> RunOutputs:
    """Replay ``log_path`` through a fresh controller of ``ref``; its published signals."""
    settings, db = load_setup(ref)
    controller = Controller(settings, db)
    specs = published_signals(controller)
    capture = OutputCapture(specs)
    summary = LimitSummary()
    replay_stepped(controller, read_frames(log_path), None, summary,
                   on_tick_outputs=capture.on_tick_outputs)
    if summary.frames_in == 0:
        raise DataError(f"{log_path}: no CAN data frames (an empty log, or not a"
                        f" '{Path(log_path).suffix}' log)")
    sm = controller.signal_map.counters
    counts = {"frames_in": summary.frames_in, "frames_out": summary.frames_out,
              "frames_decoded": sm.decoded, "frames_unmapped": sm.unknown_id,
              "frames_rejected": sm.rejected()}
    return capture.finish(specs, settings.loop.period_s, counts)


def _read_reference(ref: ReferenceRef) -> RunOutputs:
    try:
        data = Path(ref.path).read_bytes()
    except OSError as exc:
        raise DataError(f"{ref.path}: cannot read the reference outputs ({exc.strerror})"
                        ) from None
    outputs = RunOutputs.from_bytes(data, ref.path)
    if outputs.sha256 != ref.sha256:
        raise DataError(f"{ref.path}: the reference outputs changed since the reference run"
                        " (content hash differs from its manifest)")
    return outputs


def _side(outputs: RunOutputs) -> dict[str, Any]:
    return {**outputs.meta["counts"], "outputs_sha256": outputs.sha256}


def _worker_name() -> str:
    if "distributed" in sys.modules:
        from distributed import get_worker

        try:
            return str(get_worker().address)
        except ValueError:
            pass
    return f"pid {os.getpid()}"


def failed_result(log: str, log_sha256: str | None, key: str | None, reason: str
                  ) -> dict[str, Any]:
    """The result of a log that could not be compared."""
    return {"format": RESULT_FORMAT, "log": log, "log_sha256": log_sha256, "key": key,
            "status": "failed", "reason": reason}


def run_log(job: Job) -> Outcome:
    """Re-simulate one log: both sides, compared (see the module docstring)."""
    started = time.perf_counter()
    cpu = time.process_time()
    outputs: bytes | None = None
    try:
        mine = controller_version_id()
        if mine != job.controller_id:
            raise DataError(f"this worker runs another controller version ({mine[:12]}, the"
                            f" client {job.controller_id[:12]}): install the same powerctl"
                            " build everywhere")
        sha, reason = hash_log(job.log_path)
        if sha is None:
            raise DataError(f"{job.log_path}: {reason}")
        if sha != job.log_sha256:
            raise DataError(f"{job.log_path}: the log changed while the run was going on")
        config = replay_setup(job.config, job.log_path)
        if isinstance(job.baseline, ReferenceRef):
            baseline = _read_reference(job.baseline)
        else:
            baseline = replay_setup(job.baseline, job.log_path)
        signals = compare_runs(config, baseline)
        outputs = config.to_bytes()
        result: dict[str, Any] = {
            "format": RESULT_FORMAT,
            "log": job.log,
            "log_sha256": job.log_sha256,
            "key": job.key,
            "status": "ok",
            "ticks": config.ticks,
            "period_s": config.period_s,
            "duration_s": round(config.ticks * config.period_s, 6),
            "identical": all(m.get("ticks_differ") == 0 for m in signals.values()),
            "config": _side(config),
            "baseline": _side(baseline),
            "signals": signals,
        }
    except (InputError, OSError) as exc:
        text = (f"{job.log_path}: cannot read ({exc.strerror or one_line(exc)})"
                if isinstance(exc, OSError) else one_line(exc))
        reason = text.replace(job.log_path, job.log)
        result = failed_result(job.log, job.log_sha256, job.key, reason)
        outputs = None
    return Outcome(result, outputs, time.perf_counter() - started, time.process_time() - cpu,
                   worker=_worker_name())
