"""The mypyc build of the hot path: never stale, never mixed with sources, and switchable off."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import controller._compiled as compiled
from controller._compiled import HOT_PATH_MODULES, source_path
from tests.both_builds import skip_unless_both_builds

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


def _fake_build(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, present: list[str],
                sources: dict[str, str], manifest: dict[str, object] | None) -> None:
    path = tmp_path / "manifest.json"
    if manifest is not None:
        path.write_text(json.dumps(manifest), encoding="utf-8")
    monkeypatch.setattr(compiled, "MANIFEST_PATH", path)
    monkeypatch.setattr(compiled, "extension_modules", lambda: list(present))
    monkeypatch.setattr(compiled, "package_sources", lambda: dict(sources))


def test_build_problem_finds_every_kind_of_mismatch(monkeypatch: pytest.MonkeyPatch,
                                                    tmp_path: Path) -> None:
    mods = ["controller.limits.combine", "controller.limits.reasons"]
    src = {"limits/combine.py": "a" * 64, "limits/reasons.py": "b" * 64, "cli.py": "c" * 64}
    good: dict[str, object] = {"modules": mods, "package_sha256": src}
    cases: list[tuple[list[str], dict[str, str], dict[str, object] | None, str]] = [
        (mods, src, None, "no manifest"),
        (mods, src, {**good, "modules": mods[:1]}, "no manifest"),
        (mods[:1], src, good, "missing for controller.limits.reasons"),
        ([*mods, "controller.thermal.model"], src, good, "unlisted modules"),
        (mods, {**src, "cli.py": "d" * 64}, good, "controller/cli.py changed"),  # an unlisted file
        (mods, {**src, "new.py": "e" * 64}, good, "controller/new.py changed"),
    ]
    for present, sources, manifest, expected in cases:
        _fake_build(monkeypatch, tmp_path, present, sources, manifest)
        problem = compiled.build_problem(mods)
        assert problem is not None and expected in problem, (expected, problem)
        assert compiled.stale_sources(mods) == present
    _fake_build(monkeypatch, tmp_path, mods, src, good)
    assert compiled.build_problem(mods) is None and compiled.stale_sources(mods) == []
    _fake_build(monkeypatch, tmp_path, [], src, None)
    assert compiled.build_problem(mods) is None, "nothing compiled: nothing to refuse"


def test_source_finder_loads_the_py_file() -> None:
    spec = compiled._SourceFinder(["controller.limits.combine"]).find_spec(
        "controller.limits.combine")
    assert spec is not None and spec.origin is not None and spec.origin.endswith("combine.py")
    assert compiled._SourceFinder(["controller.limits.combine"]).find_spec("os") is None


def test_built_hot_path_is_what_runs() -> None:
    if not compiled.build_is_current():
        pytest.skip(f"no current compiled build here ({compiled.build_problem() or 'not built'};"
                    " make compile needs a C compiler): the sources run")
    out = _run("import controller._compiled as c; print(c.hot_path_is_compiled());"
               "import controller.runtime.controller; print(len(c.compiled_modules()))",
               POWERCTL_PURE_PYTHON="0")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "True"


def test_service_reports_the_build() -> None:
    """`powerctl run -v` says at start which build runs; the pure switch is reported as such."""
    built = compiled.build_is_current()
    expected = {"0": "compiled with mypyc" if built else "pure Python", "1": "pure Python"}
    for pure, words in expected.items():
        out = _run("from controller.cli import main; raise SystemExit(main(['run', '--config',"
                   " 'config/et17.toml', '--interface', 'virtual', '--channel', 'build-report',"
                   " '--max-ticks', '2', '-v']))", POWERCTL_PURE_PYTHON=pure)
        assert out.returncode == 0, out.stderr
        assert f"hot path: {words}" in out.stderr, out.stderr


def test_both_builds_give_the_same_closed_loop_bytes(tmp_path: Path) -> None:
    """30 s of the closed-loop endurance on the compiled build and on the Python source: the CAN
    log (every frame the controller sent and received) and the signal trace are identical."""
    skip_unless_both_builds()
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


def test_receive_coerces_odd_field_types(et17_settings: Any, et17_db: Any) -> None:
    """python-can does not enforce field types: 0/1 flags, numpy IDs, bytes/memoryview/list data
    decode like the usual types on both builds; a frame that cannot be coerced is a counted
    decode error, never an exception out of the loop."""
    import can
    import numpy as np

    from controller.runtime.controller import Controller
    from sim_harness.frames import FrameFactory

    good = FrameFactory(et17_settings, et17_db).bms_pack_state(0.0, 12.5, 560.0, 80.0)
    c = Controller(et17_settings, et17_db)
    odd: list[tuple[object, object, object]] = [
        (good.arbitration_id, good.is_extended_id, bytearray(good.data)),
        (np.int64(good.arbitration_id), 0, bytes(good.data)),
        (np.uint32(good.arbitration_id), np.bool_(False), memoryview(bytes(good.data))),
        (good.arbitration_id, None, list(good.data)),
    ]
    for k, (arb, ext, data) in enumerate(odd):
        msg = can.Message(arbitration_id=good.arbitration_id, data=good.data)
        msg.arbitration_id, msg.is_extended_id, msg.data = arb, ext, data  # type: ignore[assignment]
        msg.is_error_frame = 0  # type: ignore[assignment]
        c.receive(msg, float(k))
    assert c.signal_map.counters.decoded == len(odd)
    broken = can.Message(arbitration_id=good.arbitration_id, data=good.data)
    broken.data = None  # type: ignore[assignment]
    before = c.signal_map.counters.decode_error
    c.receive(broken, 9.0)
    assert c.signal_map.counters.decode_error == before + 1
