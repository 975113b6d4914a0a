"""Offline throughput: closed-loop simulation × real time, and log replay frames/s and × real time.

Closed loop: ``powerctl sim endurance --config F --out DIR --seed N --no-plots --quiet`` (the
simulator) in a subprocess; its ``summary.json`` gives ``sim_speed_x_realtime`` (and
``total_time_s``); the wall time of the whole command, start-up included, is recorded beside it.
When the simulator is not installed yet or fails, the figure is ``None`` with the reason.

Replay: the simulator's ``DIR/can.log`` when there is one, else a synthetic drive log of the same
length written with ``sim_harness.synthetic.write_log`` (cached in the work directory by config
digest, duration and seed); the record says which. Two figures per run:

- ``end_to_end``: what ``powerctl replay LOG --out OUT.log`` does — read the log (python-can),
  ``replay_stepped``, write every sent frame with a candump writer;
- ``in_memory``: the same frames already in memory, sent frames discarded — the controller and the
  replay engine alone.

``replay_x_realtime`` is the end-to-end figure (simulated log time / wall time).
"""

from __future__ import annotations

import gc
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from controller.config.loader import load_settings
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.bench.stats import summarize_runs
from sim_harness.replay.candump import RawFrame

SIM_MODULE = "sim_harness.sim.command"


def simulator_available() -> str | None:
    """None when the closed-loop simulator is installed, else why not."""
    try:
        spec = importlib.util.find_spec(SIM_MODULE)
    except ModuleNotFoundError:
        spec = None
    if spec is None:
        return f"{SIM_MODULE} is not installed (the closed-loop simulator)"
    return None


def run_simulator(config: str, out_dir: Path, seed: int, timeout_s: float = 3600.0
                  ) -> tuple[dict[str, Any] | None, str | None]:
    """Run ``powerctl sim endurance`` once: (figures, None) or (None, reason)."""
    missing = simulator_available()
    if missing:
        return None, missing
    out_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "controller.cli", "sim", "endurance", "--config", config,
           "--out", str(out_dir), "--seed", str(seed), "--no-plots", "--quiet"]
    started = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False,
                              stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return None, f"powerctl sim endurance did not finish within {timeout_s:.0f} s"
    wall_s = time.perf_counter() - started
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return None, f"powerctl sim endurance exited {proc.returncode}: {last}"
    summary_path = out_dir / "summary.json"
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return None, f"{summary_path}: unreadable ({exc})"
    x = summary.get("sim_speed_x_realtime")
    total = summary.get("total_time_s")
    if not isinstance(x, (int, float)):
        return None, f"{summary_path} has no numeric 'sim_speed_x_realtime'"
    return {
        "sim_speed_x_realtime": float(x),
        "total_time_s": float(total) if isinstance(total, (int, float)) else None,
        "command_wall_s": wall_s,
        "command_x_realtime": (float(total) / wall_s if isinstance(total, (int, float)) and wall_s
                               else None),
        "out_dir": str(out_dir),
        "log": str(out_dir / "can.log") if (out_dir / "can.log").is_file() else None,
    }, None


def bench_closed_loop(config: str, work_dir: Path, runs: int = 3, seed: int = 1
                      ) -> dict[str, Any]:
    """Closed-loop simulation × real time over ``runs`` runs of the same seed."""
    results: list[dict[str, Any]] = []
    for r in range(runs):
        fig, reason = run_simulator(config, work_dir / f"sim_run{r}", seed)
        if fig is None:
            return {"sim_x_realtime": None, "sim_x_realtime_reason": reason,
                    "runs_done": len(results), "log": results[0]["log"] if results else None}
        results.append(fig)
    return {
        "sim_x_realtime": summarize_runs([f["sim_speed_x_realtime"] for f in results]),
        "command_x_realtime": summarize_runs(
            [f["command_x_realtime"] for f in results if f["command_x_realtime"] is not None]),
        "simulated_s": results[0]["total_time_s"],
        "log": results[0]["log"],
        "runs": runs,
        "source": "powerctl sim endurance summary.json: sim_speed_x_realtime",
    }


def _config_digest(config: str) -> str:
    return hashlib.sha256(Path(config).read_bytes()).hexdigest()[:12]


def synthetic_log(config: str, work_dir: Path, duration_s: float, seed: int = 0) -> Path:
    """A cached synthetic drive log of ``duration_s`` (written once per config digest)."""
    from sim_harness.synthetic import write_log

    work_dir.mkdir(parents=True, exist_ok=True)
    path = work_dir / f"synthetic_{_config_digest(config)}_{duration_s:.0f}s_seed{seed}.log"
    if not path.is_file():
        tmp = path.with_suffix(".partial.log")
        write_log(load_settings(config), tmp, duration_s, seed)
        os.replace(tmp, path)
    return path


def _head_raw(frames: Iterator[RawFrame], duration_s: float | None) -> Iterator[RawFrame]:
    """The frames of the first ``duration_s`` seconds (all when None)."""
    t0: float | None = None
    try:
        for f in frames:
            if duration_s is not None:
                if t0 is None:
                    t0 = f[0]
                if f[0] - t0 > duration_s:
                    return
            yield f
    finally:
        close = getattr(frames, "close", None)
        if close is not None:
            close()  # the source generator, and the log file with it


def bench_replay(config: str, log: Path, runs: int = 3, source: str = "synthetic",
                 duration_s: float | None = None) -> dict[str, Any]:
    """Replay throughput of ``log`` (its first ``duration_s`` seconds when given; see the module
    docstring), ``runs`` times each way."""
    from sim_harness.replay.candump import CandumpWriter
    from sim_harness.replay.engine import LimitSummary, replay_stepped
    from sim_harness.replay.readers import read_frames

    settings = load_settings(config)
    db = load_settings_dbc(settings)
    t0 = time.perf_counter()
    frames = list(_head_raw(read_frames(log), duration_s))
    read_s = time.perf_counter() - t0
    log_s = frames[-1][0] - frames[0][0] if frames else 0.0
    e2e_x: list[float] = []
    e2e_fps: list[float] = []
    mem_x: list[float] = []
    mem_fps: list[float] = []
    frames_out = 0
    was = gc.isenabled()

    def discard(msg: can.Message) -> None:
        return None

    with tempfile.TemporaryDirectory(prefix="powerctl-bench-") as tmp:
        out_path = Path(tmp) / "out.log"
        for _ in range(runs):
            controller = Controller(settings, db)
            # What `powerctl replay` does: the fast candump reader and writer.
            writer = CandumpWriter(out_path, settings.bus.channel)
            summary = LimitSummary()
            gc.collect()
            a = time.perf_counter()
            try:
                replay_stepped(controller, _head_raw(read_frames(log), duration_s), None,
                               summary, on_tick_outputs=writer.write_messages)
            finally:
                writer.stop()
            wall = time.perf_counter() - a
            e2e_x.append(summary.duration_s / wall)
            e2e_fps.append(summary.frames_in / wall)
            frames_out = summary.frames_out
            controller = Controller(settings, db)
            summary = LimitSummary()
            gc.collect()
            gc.disable()
            a = time.perf_counter()
            replay_stepped(controller, frames, discard, summary)
            wall = time.perf_counter() - a
            if was:
                gc.enable()
            mem_x.append(summary.duration_s / wall)
            mem_fps.append(summary.frames_in / wall)
    return {
        "replay_x_realtime": summarize_runs(e2e_x),
        "replay_frames_per_s": summarize_runs(e2e_fps),
        "in_memory_x_realtime": summarize_runs(mem_x),
        "in_memory_frames_per_s": summarize_runs(mem_fps),
        "log_read_frames_per_s": len(frames) / read_s if read_s > 0 else None,
        "log": str(log),
        "log_source": source,
        "log_duration_s": log_s,
        "replayed_first_s": duration_s,
        "frames_in": len(frames),
        "frames_out": frames_out,
        "runs": runs,
    }
