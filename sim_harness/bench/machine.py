"""What a benchmark ran on: CPU, cores, load average, and the versions of the stacks compared."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

#: Distributions whose versions go into every benchmark record (None when not installed).
VERSIONED = ("numpy", "cantools", "python-can", "filterpy", "scipy", "pybamm", "casadi",
             "pybammsolvers")


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float] | None:
    """1, 5 and 15 minute load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def versions(extra: dict[str, str | None] | None = None) -> dict[str, str | None]:
    """Python and the compared packages' versions in this interpreter."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    if extra:
        out.update(extra)
    return out


def machine() -> dict[str, Any]:
    """CPU model, logical cores (and those usable by this process), OS and interpreter."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 1
    return {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "platform": platform.platform(),
        "python_executable": sys.executable,
        "hot_path": hot_path_build(),
    }


def hot_path_build() -> dict[str, Any]:
    """Whether the controller's hot path runs mypyc-compiled (``make compile``) or as Python."""
    from controller._compiled import HOT_PATH_MODULES, compiled_modules, hot_path_is_compiled

    compiled = hot_path_is_compiled()
    return {"compiled": compiled, "compiled_modules": compiled_modules() if compiled else [],
            "of": len(HOT_PATH_MODULES)}


def git_state(repo: Path) -> dict[str, Any]:
    """The commit the benchmark ran on and whether the work tree had uncommitted changes."""
    def git(*args: str) -> str | None:
        try:
            proc = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                                  timeout=10, check=False)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return proc.stdout.strip() if proc.returncode == 0 else None

    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": git("rev-parse", "HEAD"),
            "dirty": None if status is None else bool(status)}
