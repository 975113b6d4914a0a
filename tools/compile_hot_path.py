"""Compile the controller's hot path with mypyc, in place (``make compile``).

    python tools/compile_hot_path.py              # build (skipped when the build is current)
    python tools/compile_hot_path.py --if-possible  # the same, but no C compiler is not an error
    python tools/compile_hot_path.py --clean      # remove the build: pure Python again
    python tools/compile_hot_path.py --status     # say what is compiled and whether it is current

The modules are ``controller._compiled.HOT_PATH_MODULES``; mypyc (shipped with mypy, a dev
dependency) type-checks them with the project's mypy settings and emits C that setuptools builds
with the system compiler. The extension modules land beside their sources, the shared runtime
library moved into ``controller/``, the C sources in ``build/``;
``controller/_compiled_manifest.json`` records the list and the sha256 of every ``.py`` of the
package (taken before the build) so that ``import controller`` never runs a stale build.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.machinery
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ["POWERCTL_PURE_PYTHON"] = "1"  # this tool reads the sources; it never runs the build

from controller._compiled import (  # noqa: E402  (the repository's own package, by path)
    HOT_PATH_MODULES,
    MANIFEST_PATH,
    build_is_current,
    build_problem,
    extension_modules,
    extension_paths,
    package_sources,
    source_path,
)


def _shared_libraries() -> list[Path]:
    """mypyc's shared runtime library: built in the root, moved into the package."""
    return sorted([*ROOT.glob("*__mypyc.*"), *(ROOT / "controller").glob("*__mypyc.*")])


def _is_current() -> bool:
    return build_is_current() and bool(_shared_libraries())


def clean() -> None:
    """Remove every compiled artefact of the hot path (also of modules no longer listed)."""
    suffixes = tuple(importlib.machinery.EXTENSION_SUFFIXES)
    for path in (ROOT / "controller").rglob("*"):
        if path.name.endswith(suffixes):
            path.unlink()
    for path in _shared_libraries():
        path.unlink()
    MANIFEST_PATH.unlink(missing_ok=True)
    shutil.rmtree(ROOT / "build", ignore_errors=True)


def _compiler() -> str | None:
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(cc)


def build(if_possible: bool) -> int:
    """Compile the hot path; 0 on success (or when skipped with ``if_possible``)."""
    if _is_current():
        print(f"compile: the hot path is compiled and current ({len(HOT_PATH_MODULES)} modules)")
        return 0
    if _compiler() is None:
        print("compile: no C compiler found (the hot path stays pure Python)", file=sys.stderr)
        return 0 if if_possible else 1
    clean()
    sources = [str(source_path(m).relative_to(ROOT)) for m in HOT_PATH_MODULES]
    log_path = ROOT / "build" / "mypyc.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    started = dt.datetime.now(dt.UTC)
    # hashed before the build: a file saved while mypyc runs is never vouched for
    sources_before = package_sources()
    # no FMA contraction (GCC's default where the target has FMA, e.g. aarch64): compiled float
    # arithmetic then rounds exactly like the interpreter's, which the bit-for-bit tests check
    cflags = (os.environ.get("CFLAGS", "") + " -ffp-contract=off").strip()
    returncode = _run_mypyc(sources, cflags, log_path)
    if returncode != 0:
        tail = log_path.read_text(encoding="utf-8").strip().splitlines()[-1:]
        print(f"compile: mypyc failed (exit {returncode}; see {log_path}): "
              f"{tail[0] if tail else ''}", file=sys.stderr)
        clean_keep_log(log_path)
        return 1
    import mypy.version

    built = sorted(ROOT.glob("*__mypyc.*"))
    if len(built) != 1:
        print(f"compile: expected one shared mypyc library in {ROOT}, found {len(built)}",
              file=sys.stderr)
        clean_keep_log(log_path)
        return 1
    if package_sources() != sources_before:
        print("compile: a source changed during the build; run it again", file=sys.stderr)
        clean_keep_log(log_path)
        return 1
    shared = built[0].rename(ROOT / "controller" / built[0].name)
    manifest = {
        "built_utc": started.isoformat(timespec="seconds"),
        "mypy": mypy.version.__version__,
        "python": sys.version.split()[0],
        "shared_library": shared.name.split(".")[0],
        "shared_library_file": shared.name,
        "cflags": cflags,
        "modules": list(HOT_PATH_MODULES),
        "package_sha256": sources_before,
    }
    MANIFEST_PATH.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    took = (dt.datetime.now(dt.UTC) - started).total_seconds()
    print(f"compile: {len(HOT_PATH_MODULES)} hot-path modules compiled with mypyc in {took:.0f} s")
    return 0


def _run_mypyc(sources: list[str], cflags: str, log_path: Path) -> int:
    """Run mypyc, its output into ``log_path``; say which stage it is in (a line per stage, and
    a bar over the module extensions on a terminal). Returns mypyc's exit code."""
    from sim_harness.progress import bar

    n = len(sources)
    print(f"compile: mypyc type-checks the {n} hot-path modules and writes their C code "
          f"(log: {log_path.relative_to(ROOT)}) ...", flush=True)
    stage = "check"
    with log_path.open("w", encoding="utf-8") as log, subprocess.Popen(
            [sys.executable, "-m", "mypyc", *sources], cwd=ROOT,
            env={**os.environ, "CFLAGS": cflags}, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True) as proc:
        assert proc.stdout is not None
        modules = None
        for line in proc.stdout:
            log.write(line)
            if not line.startswith("building '"):
                continue
            name = line.split("'")[1]
            if name.endswith("__mypyc") and stage == "check":
                stage = "shared"
                print("compile: the C compiler builds the shared library (the longest step) ...",
                      flush=True)
            elif stage == "shared":
                stage = "modules"
                print(f"compile: building the {n} module extensions ...", flush=True)
                modules = bar(desc="compile", total=n, unit=" module")
            if modules is not None:
                modules.set_postfix_str(name, refresh=False)
                modules.update(1)
        if modules is not None:
            modules.close()
    return proc.returncode


def clean_keep_log(log_path: Path) -> None:
    """Clean a failed build but keep its log for reading."""
    text = log_path.read_text(encoding="utf-8")
    clean()
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log_path.write_text(text, encoding="utf-8")


def status() -> int:
    """Print which modules are compiled and whether the build is current."""
    compiled = [m for m in HOT_PATH_MODULES if extension_paths(m)]
    problem = build_problem()
    state = ("not compiled" if not extension_modules()
             else "current" if problem is None else f"not used: {problem}")
    print(f"compile: {len(compiled)}/{len(HOT_PATH_MODULES)} hot-path modules compiled, {state}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--clean", action="store_true", help="remove the build")
    group.add_argument("--status", action="store_true", help="report the build's state")
    parser.add_argument("--if-possible", action="store_true",
                        help="without a C compiler, stay pure Python (exit 0)")
    args = parser.parse_args(argv)
    if args.clean:
        clean()
        print("compile: removed; the hot path runs pure Python")
        return 0
    if args.status:
        return status()
    return build(args.if_possible)


if __name__ == "__main__":
    raise SystemExit(main())
