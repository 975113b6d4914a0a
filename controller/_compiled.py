"""The compiled hot path: which modules mypyc compiles, and the guard against a stale build.

``make compile`` (``tools/compile_hot_path.py``) compiles :data:`HOT_PATH_MODULES` with mypyc into
extension modules beside their sources and records the list and the sha256 of every ``.py`` of the
package in ``controller/_compiled_manifest.json``. Python prefers an extension module over the
``.py`` of the same name, so a build left behind after an edit would run old code. This module
runs first in ``import controller``: unless the manifest vouches for exactly the extensions present
and no source of the package changed (:func:`build_problem`), or when ``POWERCTL_PURE_PYTHON=1``
is set, every listed and every compiled module is imported from its Python source instead (all of
them: compiled modules of one build call each other's native classes directly, so they are never
mixed with sources).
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
    "controller.battery.extension_state",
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


def package_sources() -> dict[str, str]:
    """sha256 (hex) of every ``.py`` file of the package, by path relative to it: compiled code
    also embeds what it assumed of the modules it imports (attribute types, signatures), so an
    edit anywhere in the package invalidates the build."""
    return {p.relative_to(PACKAGE_DIR).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(PACKAGE_DIR.rglob("*.py"))}


def extension_modules() -> list[str]:
    """Every module of the package with an extension file beside its source, listed or not."""
    names = []
    for p in sorted(PACKAGE_DIR.rglob("*.py")):
        parts = p.relative_to(PACKAGE_DIR).with_suffix("").parts
        if parts[-1] != "__init__":
            name = ".".join(("controller", *parts))
            if extension_paths(name):
                names.append(name)
    return names


def read_manifest() -> dict[str, Any]:
    """The build's manifest (empty when there is none or it is unreadable)."""
    try:
        manifest = json.loads(MANIFEST_PATH.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return manifest if isinstance(manifest, dict) else {}


def build_problem(modules: Sequence[str] = HOT_PATH_MODULES,
                  compiled: Sequence[str] | None = None) -> str | None:
    """Why the compiled extensions present must not run (None: they are the current build).

    They run only when the manifest vouches for exactly ``modules``, every one of them has its
    extension and no other module has one, and no ``.py`` of the package changed since."""
    present = extension_modules() if compiled is None else list(compiled)
    if not present:
        return None
    manifest = read_manifest()
    recorded = manifest.get("package_sha256")
    if not isinstance(recorded, dict) or manifest.get("modules") != list(modules):
        return "no manifest of this build's module list"
    if set(present) != set(modules):
        missing = sorted(set(modules) - set(present))
        extra = sorted(set(present) - set(modules))
        return ("extensions missing for " + ", ".join(missing) if missing
                else "extensions of unlisted modules: " + ", ".join(extra))
    current = package_sources()
    changed = sorted(k for k in recorded.keys() | current.keys()
                     if recorded.get(k) != current.get(k))
    if changed:
        more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
        return f"controller/{changed[0]}{more} changed since `make compile`"
    return None


def build_is_current(modules: Sequence[str] = HOT_PATH_MODULES) -> bool:
    """True when extensions are present and :func:`build_problem` finds nothing against them."""
    present = extension_modules()
    return bool(present) and build_problem(modules, present) is None


def stale_sources(modules: Sequence[str] = HOT_PATH_MODULES) -> list[str]:
    """Compiled modules that must not run: all of them when :func:`build_problem` finds one."""
    present = extension_modules()
    return present if build_problem(modules, present) else []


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
    present = extension_modules()
    if not present:
        return  # nothing compiled: the sources run as they are
    forced = os.environ.get(PURE_PYTHON_ENV, "") not in ("", "0")
    problem = None if forced else build_problem(HOT_PATH_MODULES, present)
    if forced or problem:
        # every listed and every compiled module from source: never a mix of the two
        sys.meta_path.insert(0, _SourceFinder((*HOT_PATH_MODULES, *present)))
        if problem:
            print(f"powerctl: {problem}: running the Python source of the whole hot path"
                  " (run `make compile` to rebuild it)", file=sys.stderr)
        return
    _load_shared_library()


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
