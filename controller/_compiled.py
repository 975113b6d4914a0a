"""The compiled hot path: which modules mypyc compiles, and the guard against a stale build.

``make compile`` (``tools/compile_hot_path.py``) compiles :data:`HOT_PATH_MODULES` with mypyc into
extension modules beside their sources and records each source's sha256 in
``controller/_compiled_manifest.json``. Python prefers an extension module over the ``.py`` of the
same name, so a build left behind after a source was edited would run old code. This module runs
first in ``import controller``: where any compiled module's source no longer matches the manifest
(or no manifest vouches for an extension), or ``POWERCTL_PURE_PYTHON=1`` is set, every module of
the list is imported from its Python source instead (all of them: compiled modules of one build
call each other's native classes directly, so they are never mixed with sources).
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType
from typing import Any

#: The modules of the per-tick path, compiled together by mypyc (one build, one shared library).
#: Not listed: modules that rebind methods on instances or generate code at run time in ways
#: mypyc's native classes do not allow (``controller.thermal.model``), numpy-bound ones
#: (``controller.thermal.horizon``; its scalar root find is ``crossing``) and everything that
#: runs only at start-up or offline.
HOT_PATH_MODULES: tuple[str, ...] = (
    "controller.can_codec",
    "controller.can_crc",
    "controller.battery.ekf",
    "controller.battery.tables",
    "controller.limits.battery_limits",
    "controller.limits.calculator",
    "controller.limits.combine",
    "controller.limits.derating",
    "controller.limits.reasons",
    "controller.runtime.battery_estimator",
    "controller.runtime.bus_io",
    "controller.runtime.controller",
    "controller.runtime.motor_estimator",
    "controller.runtime.outputs",
    "controller.runtime.signal_map",
    "controller.thermal.crossing",
    "controller.thermal.kernel",
    "controller.thermal.roots",
    "controller.vehicle.range_estimator",
)

PACKAGE_DIR = Path(__file__).resolve().parent
MANIFEST_PATH = PACKAGE_DIR / "_compiled_manifest.json"
PURE_PYTHON_ENV = "POWERCTL_PURE_PYTHON"


def source_path(module: str) -> Path:
    """The ``.py`` file of a module of this package."""
    parts = module.split(".")
    return PACKAGE_DIR.joinpath(*parts[1:]).with_suffix(".py")


def extension_paths(module: str) -> list[Path]:
    """Compiled extension files present for ``module`` (empty when it is not compiled)."""
    src = source_path(module)
    return [p for suffix in importlib.machinery.EXTENSION_SUFFIXES
            if (p := src.with_name(src.stem + suffix)).is_file()]


def source_sha256(module: str) -> str:
    """sha256 of a module's source file (hex)."""
    return hashlib.sha256(source_path(module).read_bytes()).hexdigest()


def read_manifest() -> dict[str, Any]:
    """The build's manifest (empty when there is none or it is unreadable)."""
    try:
        manifest = json.loads(MANIFEST_PATH.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return manifest if isinstance(manifest, dict) else {}


def stale_sources(modules: Sequence[str] = HOT_PATH_MODULES) -> list[str]:
    """Modules whose extension exists but whose source the manifest does not vouch for."""
    compiled = [m for m in modules if extension_paths(m)]
    if not compiled:
        return []
    recorded = read_manifest().get("sources_sha256")
    if not isinstance(recorded, dict):
        return compiled
    return [m for m in compiled if recorded.get(m) != source_sha256(m)]


def _load_shared_library() -> None:
    """Import mypyc's shared runtime library of the build (kept inside this package, under the
    top-level name the compiled modules import it by)."""
    manifest = read_manifest()
    name, file_name = manifest.get("shared_library"), manifest.get("shared_library_file")
    if not isinstance(name, str) or not isinstance(file_name, str) or name in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(name, PACKAGE_DIR / file_name)
    if spec is None or spec.loader is None:
        return
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)


class _SourceFinder:
    """A meta-path finder that imports the listed modules from their ``.py`` files."""

    def __init__(self, modules: Sequence[str]) -> None:
        self.modules = frozenset(modules)

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        if fullname not in self.modules:
            return None
        return importlib.util.spec_from_file_location(fullname, source_path(fullname))


def _install_guard() -> None:
    forced = os.environ.get(PURE_PYTHON_ENV, "") not in ("", "0")
    stale = [] if forced else stale_sources()
    if forced or stale:
        sys.meta_path.insert(0, _SourceFinder(HOT_PATH_MODULES))
    elif any(extension_paths(m) for m in HOT_PATH_MODULES[:1]):
        _load_shared_library()
    if stale:
        first = source_path(stale[0]).relative_to(PACKAGE_DIR.parent)
        more = f" (and {len(stale) - 1} more)" if len(stale) > 1 else ""
        print(f"powerctl: {first}{more} changed since `make compile`: running the Python source "
              "of the whole hot path (run `make compile` to rebuild it)", file=sys.stderr)


def compiled_modules() -> list[str]:
    """The hot-path modules imported so far that run compiled (for benchmark records)."""
    suffixes = tuple(importlib.machinery.EXTENSION_SUFFIXES)
    return [name for name in HOT_PATH_MODULES
            if (mod := sys.modules.get(name)) is not None
            and str(getattr(mod, "__file__", "") or "").endswith(suffixes)]


def hot_path_is_compiled() -> bool:
    """True when the controller's hot path runs from the mypyc build."""
    import controller.runtime.controller  # noqa: F401  (import it to see where it comes from)

    return "controller.runtime.controller" in compiled_modules()
