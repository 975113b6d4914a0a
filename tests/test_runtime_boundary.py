"""The runtime boundary: what `powerctl run` imports, and the car's install (core dependencies).

`powerctl run` runs in a child process (virtual bus, recording, telemetry on: every optional
start-up path of the service) and reports the modules it imported. Nothing offline may be among
them, and the core dependencies in pyproject.toml are exactly the distributions that
``controller/`` imports, each of them imported by that run.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

from tests.cli_fixtures import CONFIG_ET17, REPO
from tests.telemetry_rig import free_port

#: Never on the car: offline tools and the libraries only they use.
OFFLINE = ("sim_harness", "scipy", "matplotlib", "filterpy", "tqdm", "dask", "pybamm")

_RUN_AND_REPORT = """
import json, sys
from controller.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "modules": sorted(sys.modules)}))
"""


@pytest.fixture(scope="module")
def run_modules(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    """The modules a short `powerctl run` (recording, telemetry on) had imported at its end."""
    record = tmp_path_factory.mktemp("run") / "frames.log"
    args = ["run", "--config", str(CONFIG_ET17), "--interface", "virtual", "--max-ticks", "20",
            "--record", str(record), "--telemetry", "--telemetry-port", str(free_port())]
    res = subprocess.run([sys.executable, "-c", _RUN_AND_REPORT, *args], cwd=REPO,
                         capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert report["rc"] == 0, res.stderr
    assert record.stat().st_size > 0  # the run did send frames
    return list(report["modules"])


def _core_dependencies() -> set[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    return {_normalise(re.split(r"[\s<>=!~;\[]", dep, maxsplit=1)[0])
            for dep in project["dependencies"]}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _third_party_imports(package: Path) -> set[str]:
    """Top-level names of the non-standard-library modules imported anywhere in ``package``
    (at module level and inside functions)."""
    names: set[str] = set()
    for path in package.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != package.name}


def test_powerctl_run_imports_no_offline_tools(run_modules: list[str]) -> None:
    bad = [m for m in run_modules if m.split(".")[0] in OFFLINE]
    assert not bad, f"`powerctl run` imported offline modules: {bad}"


def test_core_dependencies_are_exactly_what_run_imports(run_modules: list[str]) -> None:
    distributions = packages_distributions()
    imported_by_controller = set()
    for name in _third_party_imports(REPO / "controller"):
        assert name in distributions, f"controller/ imports {name!r}, which is not installed"
        imported_by_controller.update(_normalise(d) for d in distributions[name])
    assert imported_by_controller == _core_dependencies()
    loaded = {m.split(".")[0] for m in run_modules}
    never_loaded = [
        name for name in _third_party_imports(REPO / "controller") if name not in loaded
    ]
    assert not never_loaded, f"core dependencies `powerctl run` does not import: {never_loaded}"
