"""What a re-simulation result depends on, as hashes: the controller's version and each set-up.

- **Controller version**: the package version, the sha256 of every source file that shapes a
  result (the ``controller`` package, the replay engine, this package), the build the hot path
  runs (Python source, or the mypyc extensions with their own sha256) and the versions of the
  libraries that decode and compute (numpy, cantools, python-can) and of Python.
- **Set-up**: the vehicle config file and every file it points to (DBC files, the cell parameter
  file, the motor thermal parameter file), each by sha256.

The cache key of one log's result hashes the log's sha256, both sides and the controller version.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from controller.config.settings import Settings
from controller.errors import ConfigError
from sim_harness.datasets.registry import sha256_of

#: Bumped when the result or outputs format changes: old cached results are then recomputed.
RESULT_FORMAT = "powerctl.resim.result/1"
#: Libraries whose version can change a result.
VERSIONED_LIBRARIES = ("numpy", "cantools", "python-can")
_SIM_HARNESS = Path(__file__).resolve().parents[1]
#: Offline sources that shape a result besides the controller package.
RESULT_SOURCE_DIRS = (_SIM_HARNESS / "replay", _SIM_HARNESS / "resim")


def canonical_sha256(obj: Any) -> str:
    """sha256 of ``obj`` as canonical JSON (sorted keys, no whitespace)."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


@functools.cache
def controller_version() -> dict[str, Any]:
    """The controller version this process runs (computed once per process)."""
    from controller import __version__
    from controller._compiled import (
        HOT_PATH_MODULES,
        extension_paths,
        hot_path_is_compiled,
        package_sources,
    )

    sources = {f"controller/{rel}": sha for rel, sha in package_sources().items()}
    for directory in RESULT_SOURCE_DIRS:
        for path in sorted(directory.glob("*.py")):
            sources[f"sim_harness/{directory.name}/{path.name}"] = sha256_of(path)
    build = "python"
    if hot_path_is_compiled():
        # every module of the build (not only those imported so far: that depends on the caller)
        ext = {p.name: sha256_of(p) for m in HOT_PATH_MODULES for p in extension_paths(m)}
        build = f"mypyc {canonical_sha256(ext)}"
    libs: dict[str, str | None] = {}
    for name in VERSIONED_LIBRARIES:
        try:
            libs[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            libs[name] = None
    return {
        "package": __version__,
        "sources_sha256": canonical_sha256(sources),
        "build": build,
        "python": ".".join(platform.python_version_tuple()[:2]),
        "libraries": libs,
    }


def controller_version_id() -> str:
    """sha256 of :func:`controller_version`: one string to compare between client and workers."""
    return canonical_sha256(controller_version())


@dataclass(frozen=True)
class SetupIdentity:
    """A vehicle config and the files it points to, each with its sha256."""

    #: The config file as the user named it.
    config: str
    #: (role, path as written in the config, sha256) of the config file and each file it names.
    files: tuple[tuple[str, str, str], ...]

    @property
    def fingerprint(self) -> str:
        """sha256 over every file's role and content hash."""
        return canonical_sha256([[role, sha] for role, _, sha in self.files])

    def as_json(self) -> dict[str, Any]:
        """The manifest's record of this set-up."""
        return {
            "config": self.config,
            "fingerprint": self.fingerprint,
            "files": [{"role": r, "path": p, "sha256": s} for r, p, s in self.files],
        }


def referenced_files(settings: Settings) -> list[tuple[str, str]]:
    """(role, path as written) of every file the controller loads for ``settings``."""
    files = [("dbc", f) for f in settings.dbc.files]
    files.append(("cell_params", settings.battery.cell_params))
    if settings.motor.thermal_params:
        files.append(("motor_thermal_params", settings.motor.thermal_params))
    return files


def setup_identity(config: str, settings: Settings) -> SetupIdentity:
    """Hash ``config`` (loaded as ``settings``) and every file it points to."""
    entries = [("config", Path(config).name, _sha256(Path(config), config, "config file"))]
    for role, written in referenced_files(settings):
        entries.append((role, written, _sha256(settings.resolve(written), config, role)))
    return SetupIdentity(config, tuple(entries))


def _sha256(path: Path, config: str, role: str) -> str:
    try:
        return sha256_of(path)
    except OSError as exc:
        raise ConfigError(f"{config}: cannot read the {role} file {path} ({exc.strerror})"
                          ) from None


def cache_key(log_sha256: str, config_fingerprint: str, baseline: dict[str, str],
              controller_id: str) -> str:
    """The key of one log's result: the log, both sides, the controller and the result format."""
    return canonical_sha256({
        "format": RESULT_FORMAT,
        "log": log_sha256,
        "config": config_fingerprint,
        "baseline": baseline,
        "controller": controller_id,
    })
