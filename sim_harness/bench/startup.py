"""Start-up on the car: process start to the first ``PowerLimits`` frame, seen from the bus.

This process opens the ``zenoh`` python-can interface on a private loopback port (its hub lives
here) and starts ``powerctl run --interface zenoh`` on the same channel as a child process. The
time is taken in this process only, from just before the child is spawned (fork and exec
included) to the arrival of the child's first ``PowerLimits`` frame: one clock, no cross-process
clock error. The child then gets SIGTERM (its last frame, Status = FAULT) and must exit 0.

A second child measures what the start-up imports: ``import controller.service`` [s], the number
of modules it loads and the process's peak RSS [MB] afterwards (``VmHWM``: ``ru_maxrss`` would
carry the parent's size over the fork). An interpreter that has the
``mf4`` extra (asammdf, pandas) pays for it at ``import can`` (python-can imports asammdf
eagerly when it is installed); the car's install (``pip install .``) does not have it, so the
record says whether it was importable.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from sim_harness.bench.stats import summarize_runs

#: Start-up aim: first PowerLimits frame within this long after process start [s].
FIRST_FRAME_BUDGET_S = 0.5
_REPO = Path(__file__).resolve().parents[2]
_FIRST_FRAME_TIMEOUT_S = 30.0

_IMPORT_PROBE = """
import importlib.util, json, sys, time
t0 = time.perf_counter()
import controller.service
import_s = time.perf_counter() - t0
print(json.dumps({
    "import_s": import_s,
    "modules": len(sys.modules),
    "max_rss_mb": [int(line.split()[1]) / 1024.0 for line in open("/proc/self/status")
                   if line.startswith("VmHWM:")][0],
    "mf4_extra_installed": importlib.util.find_spec("asammdf") is not None,
    "offline_modules": sorted(m for m in sys.modules
                              if m.split(".")[0] in ("scipy", "matplotlib", "filterpy",
                                                     "sim_harness", "tqdm")),
}))
"""


def _power_limits_id(config: str) -> int:
    from controller.config.loader import load_settings
    from controller.runtime.dbc import load_settings_dbc

    return int(load_settings_dbc(load_settings(config)).get_message_by_name(
        "PowerLimits").frame_id)


def _first_frame_s(bus: Any, python: str, config: str, channel: str, port: int,
                   frame_id: int) -> tuple[float | None, str]:
    """Seconds from spawning ``powerctl run`` to its first PowerLimits frame on ``bus``."""
    while bus.recv(timeout=0.0) is not None:  # frames of an earlier run
        pass
    cmd = [python, "-m", "controller.cli", "run", "--config", config, "--interface", "zenoh",
           "--channel", channel, "--bus-option", f"port={port}"]
    t0 = time.perf_counter()
    child = subprocess.Popen(cmd, cwd=_REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True)
    first: float | None = None
    try:
        deadline = t0 + _FIRST_FRAME_TIMEOUT_S
        while first is None and time.perf_counter() < deadline and child.poll() is None:
            msg = bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == frame_id:
                first = time.perf_counter() - t0
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        try:
            _, err = child.communicate(timeout=20.0)
        except subprocess.TimeoutExpired:
            child.kill()
            _, err = child.communicate()
    if first is None:
        last = (err or "").strip().splitlines()[-1:] or ["no output"]
        return None, (f"no PowerLimits frame within {_FIRST_FRAME_TIMEOUT_S:g} s (exit"
                      f" {child.returncode}: {last[0]})")
    if child.returncode != 0:
        return first, f"the controller exited {child.returncode} after SIGTERM"
    return first, ""


def _import_probe(python: str) -> dict[str, Any]:
    res = subprocess.run([python, "-c", _IMPORT_PROBE], cwd=_REPO, capture_output=True,
                         text=True, timeout=120, check=False)
    if res.returncode != 0:
        return {"import_reason": (res.stderr.strip().splitlines() or ["failed"])[-1]}
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def bench_startup(config: str, runs: int, python: str | None = None) -> dict[str, Any]:
    """First-frame latency over ``runs`` starts of ``powerctl run`` and the import figures."""
    import can

    from sim_harness.bench_zenoh import _free_port

    py = python or sys.executable
    port = _free_port()
    channel = f"powerctl-startup-{port}"
    frame_id = _power_limits_id(config)
    firsts: list[float] = []
    problems: list[str] = []
    bus = can.Bus(interface="zenoh", channel=channel, port=str(port), ignore_config=True)
    try:
        for _ in range(runs):
            first, problem = _first_frame_s(bus, py, config, channel, port, frame_id)
            if first is not None:
                firsts.append(first)
            if problem:
                problems.append(problem)
    finally:
        bus.shutdown()
    imports = [_import_probe(py) for _ in range(runs)]
    ok = [r for r in imports if "import_s" in r]
    out: dict[str, Any] = {
        "python": py,
        "runs": runs,
        "first_frame_s": summarize_runs(firsts) if firsts else None,
        "first_frame_budget_s": FIRST_FRAME_BUDGET_S,
        "import_service_s": summarize_runs([r["import_s"] for r in ok]) if ok else None,
        "modules_imported": ok[0]["modules"] if ok else None,
        "max_rss_mb": summarize_runs([r["max_rss_mb"] for r in ok]) if ok else None,
        "mf4_extra_installed": ok[0]["mf4_extra_installed"] if ok else None,
        "offline_modules": ok[0]["offline_modules"] if ok else None,
    }
    if problems:
        out["first_frame_reason"] = "; ".join(sorted(set(problems)))
    if not ok:
        out["import_reason"] = imports[0].get("import_reason")
    return out


def notes(st: dict[str, Any]) -> list[str]:
    """The section's remarks for the table (interpreter, extras, failures)."""
    out = [f"start-up: {st['runs']} start(s) of `powerctl run --interface zenoh` in {st['python']}"
           f"; {st.get('modules_imported')} modules after `import controller.service`"]
    if st.get("mf4_extra_installed"):
        out.append("start-up: this interpreter has the mf4 extra (asammdf, pandas), which"
                   " python-can imports at `import can`; the car's install (`pip install .`)"
                   " does not (--car-python PY measures one)")
    for key in ("first_frame_reason", "import_reason"):
        if st.get(key):
            out.append(f"start-up: {st[key]}")
    return out
