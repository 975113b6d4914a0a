"""python-can's own generic bus tests, unedited, against the ``zenoh`` interface (back-to-back
classes 5 times in a row). The source distribution of the installed python-can comes from the
package registry once and is cached (``tests/python_can_suite.py``); without the registry the test
skips and says why."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests import python_can_suite


@pytest.mark.timeout(1200)
def test_python_can_generic_bus_tests_pass_on_zenoh() -> None:
    try:
        python_can_suite.sdist_tree()
    except python_can_suite.SdistUnavailable as exc:
        pytest.skip(str(exc))
    proc = python_can_suite.run(back2back_repeat=5)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    opened = re.search(r"zenoh buses opened as 'virtual': (\d+)", out)
    assert opened is not None and int(opened.group(1)) >= 20, out[-2000:]
    summary = re.search(r"(\d+) passed, (\d+) skipped", out)
    assert summary is not None, out[-2000:]
    passed, skipped = int(summary.group(1)), int(summary.group(2))
    # Every skip is python-can's own: its two "TODO" back-to-back tests, and the timing tests it
    # skips itself when the CI variable is set.
    reasons = re.findall(r"^SKIPPED \[\d+\] \S+: (.*)$", out, flags=re.MULTILINE)
    foreign = [r for r in reasons if not (r.startswith("TODO:") or "CI server" in r)]
    assert not foreign, foreign
    # back-to-back: 34 tests per run, 5 runs; the other modules: 32
    assert passed + skipped >= 5 * 34 + 32, out[-2000:]
    assert passed >= 5 * 28 + 30, out[-2000:]
    assert "failed" not in out.splitlines()[-1]


def test_unknown_module_names_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown module"):
        python_can_suite.pytest_command(python_can_suite.cache_dir(), only=["nope"])


def test_a_missing_registry_is_reported_not_raised(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """No cache and no registry: SdistUnavailable with pip's reason (the suite test then skips)."""
    monkeypatch.setenv("POWERCTL_PYTHON_CAN_CACHE", str(tmp_path))
    monkeypatch.setenv("PIP_INDEX_URL", "http://127.0.0.1:9/simple")
    monkeypatch.setenv("PIP_NO_INDEX", "1")
    with pytest.raises(python_can_suite.SdistUnavailable, match="not downloadable"):
        python_can_suite.sdist_tree("4.6.1")
