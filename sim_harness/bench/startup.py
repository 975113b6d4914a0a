"""Start-up on the car: process start to the first ``PowerLimits`` frame, seen from the bus.

This process opens the ``zenoh`` python-can interface on a private loopback port (its hub lives
here) and starts ``powerctl run --interface zenoh`` on the same channel as a child process. The
time is taken in this process only, from just before the child is spawned (fork and exec
included) to the arrival of the child's first ``PowerLimits`` frame: one clock, no cross-process
clock error. The child then gets SIGTERM (its last frame, Status = FAULT) and must exit 0.

The first start runs with an empty boot-frame cache (a private folder: the first start on a car,
or the first after its config or DBC changed) and is reported on its own; the other starts find
the boot frame the first one cached (``controller/runtime/boot_frame.py``), as every later start
of the car does. Every first frame is decoded: its limits must be 0.

A second child measures what the start-up imports: ``import controller.service`` [s], the number
of modules it loads and the process's peak RSS [MB] afterwards (``VmHWM``: ``ru_maxrss`` would
carry the parent's size over the fork). An interpreter that has the
``mf4`` extra (asammdf, pandas) pays for it at ``import can`` (python-can imports asammdf
eagerly when it is installed); the car's install (``pip install .``) does not have it, so the
record says whether it was importable.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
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


def _power_limits(config: str) -> Any:
    """The PowerLimits message (cantools) of the config's DBC files."""
    from controller.config.loader import load_settings
    from controller.runtime.dbc import load_settings_dbc

    return load_settings_dbc(load_settings(config)).get_message_by_name("PowerLimits")


def _first_frame_s(bus: Any, python: str, config: str, channel: str, port: int,
                   message: Any, env: dict[str, str]) -> tuple[float | None, str]:
    """Seconds from spawning ``powerctl run`` to its first PowerLimits frame on ``bus``; a
    problem (no frame, a limit above 0, a bad exit) as the second item."""
    from controller.runtime.boot_frame import LIMIT_SIGNALS

    while bus.recv(timeout=0.0) is not None:  # frames of an earlier run
        pass
    cmd = [python, "-m", "controller.cli", "run", "--config", config, "--interface", "zenoh",
           "--channel", channel, "--bus-option", f"port={port}"]
    t0 = time.perf_counter()
    child = subprocess.Popen(cmd, cwd=_REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True, env=env)
    first: float | None = None
    unsafe = ""
    try:
        deadline = t0 + _FIRST_FRAME_TIMEOUT_S
        while first is None and time.perf_counter() < deadline and child.poll() is None:
            msg = bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == message.frame_id:
                first = time.perf_counter() - t0
                values = message.decode(bytes(msg.data), decode_choices=False)
                if any(values[name] != 0 for name in LIMIT_SIGNALS):
                    unsafe = f"a first frame with a limit above 0: {values}"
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
    if unsafe:
        return first, unsafe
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
    """First-frame latency over ``runs`` starts of ``powerctl run`` (after one start with an
    empty boot-frame cache) and the import figures."""
    import can

    from controller.runtime.boot_frame import CACHE_DIR_ENV
    from sim_harness.bench_zenoh import _free_port

    py = python or sys.executable
    port = _free_port()
    channel = f"powerctl-startup-{port}"
    message = _power_limits(config)
    firsts: list[float] = []
    uncached: float | None = None
    problems: list[str] = []
    bus = can.Bus(interface="zenoh", channel=channel, port=str(port), ignore_config=True)
    try:
        with tempfile.TemporaryDirectory(prefix="powerctl-boot-cache-") as cache:
            # the car's install has its bytecode compiled (pip does at install time)
            env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
            env[CACHE_DIR_ENV] = cache
            for k in range(runs + 1):
                first, problem = _first_frame_s(bus, py, config, channel, port, message, env)
                if k == 0:
                    uncached = first
                elif first is not None:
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
        "first_frame_uncached_s": uncached,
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
    uncached = st.get("first_frame_uncached_s")
    out = [f"start-up: {st['runs']} start(s) of `powerctl run --interface zenoh` in {st['python']}"
           f" with the boot frame cached by a first start (that one, which also wrote the bytecode"
           f" cache if there was none: {'—' if uncached is None else format(uncached, '.2f')} s"
           " to its first frame);"
           f" {st.get('modules_imported')} modules after `import controller.service`"]
    if st.get("mf4_extra_installed"):
        out.append("start-up: this interpreter has the mf4 extra (asammdf, pandas), which"
                   " python-can imports at `import can`; the car's install (`pip install .`)"
                   " does not (--car-python PY measures one)")
    for key in ("first_frame_reason", "import_reason"):
        if st.get(key):
            out.append(f"start-up: {st[key]}")
    return out
