"""Run a snippet on the mypyc build and on the Python source (for compiled = pure tests)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import controller._compiled as compiled

REPO = Path(__file__).resolve().parents[1]


def skip_unless_both_builds() -> None:
    """Skip when the suite runs pure (its compiled pass compares) or no current build is here."""
    if os.environ.get("POWERCTL_PURE_PYTHON", "") not in ("", "0"):
        pytest.skip("the suite's compiled pass runs this comparison of both builds")
    if not compiled.build_is_current():
        pytest.skip("the hot path is not compiled (and current) here: nothing to compare")


def stdout_of_both_builds(code: str, timeout_s: float = 300.0, **env: str) -> tuple[str, str]:
    """(compiled, source) stdout of ``python -c code`` in the repository, with ``env`` added to
    the environment; skips as :func:`skip_unless_both_builds`."""
    skip_unless_both_builds()
    out = []
    for pure in ("0", "1"):
        res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                             text=True, env={**os.environ, **env, "POWERCTL_PURE_PYTHON": pure},
                             check=False, timeout=timeout_s)
        assert res.returncode == 0, res.stderr
        out.append(res.stdout)
    return out[0], out[1]
