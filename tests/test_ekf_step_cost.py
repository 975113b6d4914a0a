"""tools/experiments/ekf_step_cost.py: it times the shipped diagnosed file with and without its
charge-transfer law (no bound on the timing: real time on a shared VM) and refuses a file without
the law in one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "experiments" / "ekf_step_cost.py"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True,
                          cwd=REPO, timeout=120, check=False)


def test_prints_both_columns_for_the_diagnosed_file() -> None:
    res = _run("--steps", "200", "--runs", "1")
    assert res.returncode == 0, res.stderr
    rows = [line for line in res.stdout.splitlines() if line.startswith(("| on |", "| off |"))]
    assert len(rows) == 2
    for row in rows:
        best, median = (float(x) for x in row.strip("|").split("|")[1:3])
        assert 0.0 < best <= median
    assert "2 RC branches" in res.stdout


def test_file_without_the_law_is_one_line_exit_2() -> None:
    res = _run("--params", str(REPO / "config" / "cells" / "panasonic_18650pf_2rc.json"),
               "--steps", "200")
    assert res.returncode == 2
    err = res.stderr.strip()
    assert "\n" not in err and "ct_voltage_v" in err, err
