"""The mypyc build of the hot path: never stale, never mixed with sources, and switchable off."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import controller._compiled as compiled
from controller._compiled import HOT_PATH_MODULES, extension_paths, source_path

REPO = Path(__file__).resolve().parents[1]


def _run(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          env={**os.environ, **env}, check=False, timeout=120)


def test_every_listed_module_has_a_source() -> None:
    for module in HOT_PATH_MODULES:
        assert source_path(module).is_file(), module


def test_pure_python_switch_imports_every_module_from_source() -> None:
    out = _run("import controller.runtime.controller, controller._compiled as c;"
               "print(len(c.compiled_modules()));"
               "import controller.limits.calculator as m; print(m.__file__)",
               POWERCTL_PURE_PYTHON="1")
    assert out.returncode == 0, out.stderr
    count, path = out.stdout.split()
    assert count == "0"
    assert path.endswith(".py")
    assert out.stderr == ""


def test_stale_source_is_detected(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    module = "controller.limits.combine"
    manifest = tmp_path / "manifest.json"
    monkeypatch.setattr(compiled, "MANIFEST_PATH", manifest)
    monkeypatch.setattr(compiled, "extension_paths",
                        lambda m: [tmp_path / "x.so"] if m == module else [])
    assert compiled.stale_sources() == [module], "no manifest vouches for the extension"
    manifest.write_text(json.dumps({"sources_sha256": {module: "0" * 64}}), encoding="utf-8")
    assert compiled.stale_sources() == [module]
    manifest.write_text(json.dumps({"sources_sha256": {module: compiled.source_sha256(module)}}),
                        encoding="utf-8")
    assert compiled.stale_sources() == []


def test_source_finder_loads_the_py_file() -> None:
    spec = compiled._SourceFinder(["controller.limits.combine"]).find_spec(
        "controller.limits.combine")
    assert spec is not None and spec.origin is not None and spec.origin.endswith("combine.py")
    assert compiled._SourceFinder(["controller.limits.combine"]).find_spec("os") is None


def test_built_hot_path_is_what_runs() -> None:
    if not all(extension_paths(m) for m in HOT_PATH_MODULES):
        pytest.skip("the hot path is not compiled here (make compile; needs a C compiler)")
    if compiled.stale_sources():
        pytest.skip("the build is stale (a source changed since make compile): sources run")
    out = _run("import controller._compiled as c; print(c.hot_path_is_compiled());"
               "import controller.runtime.controller; print(len(c.compiled_modules()))",
               POWERCTL_PURE_PYTHON="0")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "True"


def test_service_reports_the_build() -> None:
    from controller.service import compiled_modules_running

    running = compiled_modules_running()
    assert bool(running) == compiled.hot_path_is_compiled()
    assert set(running) <= set(HOT_PATH_MODULES)


def test_both_builds_give_the_same_closed_loop_bytes(tmp_path: Path) -> None:
    """30 s of the closed-loop endurance on the compiled build and on the Python source: the CAN
    log (every frame the controller sent and received) and the signal trace are identical."""
    if not all(extension_paths(m) for m in HOT_PATH_MODULES) or compiled.stale_sources():
        pytest.skip("the hot path is not compiled (and current) here: nothing to compare")
    outputs = []
    for pure in ("0", "1"):
        out = tmp_path / f"pure{pure}"
        res = _run("from controller.cli import main; raise SystemExit(main(['sim', 'endurance',"
                   f" '--duration', '30', '--no-plots', '--quiet', '--out', {str(out)!r}]))",
                   POWERCTL_PURE_PYTHON=pure)
        assert res.returncode == 0, res.stderr
        outputs.append(((out / "can.log").read_bytes(), (out / "signals.csv").read_bytes()))
    assert len(outputs[0][0]) > 100_000
    assert outputs[0] == outputs[1]
