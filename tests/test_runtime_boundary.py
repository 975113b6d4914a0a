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
    imported_by_controller: set[str] = set()
    for name in _third_party_imports(REPO / "controller"):
        assert name in distributions, f"controller/ imports {name!r}, which is not installed"
        imported_by_controller.update(_normalise(d) for d in distributions[name])
    assert imported_by_controller == _core_dependencies()
    loaded = {m.split(".")[0] for m in run_modules}
    never_loaded = [
        name for name in _third_party_imports(REPO / "controller") if name not in loaded
    ]
    assert not never_loaded, f"core dependencies `powerctl run` does not import: {never_loaded}"


#: Runs the CLI with the offline packages (or ``sim_harness`` too) hidden, as on the car install.
_CLI_WITHOUT = """
import importlib.abc, json, sys
hidden = tuple(json.loads(sys.argv[1]))
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in hidden:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Hide())
from controller.cli import main
sys.exit(main(sys.argv[2:]))
"""

_OFFLINE_EXTRA = ["scipy", "matplotlib", "tqdm", "filterpy"]


def _cli_without(hidden: list[str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _CLI_WITHOUT, json.dumps(hidden), *args],
                          cwd=REPO, capture_output=True, text=True, timeout=300, check=False)


@pytest.mark.parametrize("args", [
    ("check-config", str(CONFIG_ET17)),
    ("thermal", "describe", "--config", str(CONFIG_ET17)),
    ("thermal", "check", "--config", str(CONFIG_ET17)),
    ("sim", "endurance", "--duration", "5", "--no-plots", "--out", "{tmp}"),
    ("replay", str(REPO / "tests" / "data" / "golden_input.log"), "--config", str(CONFIG_ET17),
     "--out", "{tmp}/out.log"),
])
def test_commands_the_readme_lists_as_car_install_run_without_offline_extra(
        args: tuple[str, ...], tmp_path: Path) -> None:
    res = _cli_without(_OFFLINE_EXTRA, *(a.format(tmp=tmp_path) for a in args))
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr


def test_a_command_needing_the_offline_extra_names_it_in_one_line(tmp_path: Path) -> None:
    res = _cli_without(_OFFLINE_EXTRA, "sim", "endurance", "--duration", "5",
                       "--out", str(tmp_path))
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1, res.stderr
    assert "matplotlib" in res.stderr and "pip install '.[offline]'" in res.stderr


def test_an_unavailable_command_takes_any_arguments_and_names_the_extra() -> None:
    res = _cli_without(["sim_harness"], "fit", "battery", "--data", "x.mat", "--out", "p.toml")
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1, res.stderr
    assert "unrecognized" not in res.stderr
    assert "pip install '.[offline]'" in res.stderr


def test_margin_runs_without_offline_extra(tmp_path: Path) -> None:
    from tests.test_margin import write_sim_dir

    write_sim_dir(tmp_path)
    res = _cli_without(_OFFLINE_EXTRA, "margin", "--config", str(CONFIG_ET17), "--log",
                       str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "Average battery power (kW)" in res.stdout
