"""Run python-can's own generic bus tests against the ``zenoh`` interface.

The tests come from python-can's source distribution of the installed version, downloaded once
with pip into a cache directory (``.cache/python-can/`` in the repository, or
``$POWERCTL_PYTHON_CAN_CACHE``) and run unedited: the back-to-back classes through subclasses that
set ``INTERFACE_1/2 = "zenoh"`` (``tests/python_can_zenoh_back2back.py``), the others with
python-can's ``virtual`` backend name mapped to the Zenoh bus
(``tests/python_can_zenoh_plugin.py``).

    python -m tests.python_can_suite                     # every generic module once
    python -m tests.python_can_suite --repeat 50 --only back2back   # the stress run

Exit status: pytest's (0 = all passed), 2 when the source distribution cannot be had.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import shutil
import subprocess
import sys
import tarfile
import uuid
from pathlib import Path

from tests.zenoh_rig import free_port

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CACHE = REPO / ".cache" / "python-can"

#: python-can's generic test modules run here (``back2back`` runs through our subclasses).
MODULES = {
    "back2back": "tests/python_can_zenoh_back2back.py",
    "bus": "test/test_bus.py",
    "notifier": "test/notifier_test.py",
    "listener": "test/listener_test.py",
    "message_filtering": "test/test_message_filtering.py",
    "simplecyclic": "test/simplecyclic_test.py",
    "zero_dlc": "test/zero_dlc_test.py",
    "contextmanager": "test/contextmanager_test.py",
    "network": "test/network_test.py",
}

#: Tests in those modules that do not apply to another interface, with the reason.
NOT_APPLICABLE = {
    "test/simplecyclic_test.py::SimpleCyclicSendTaskTest::test_cycle_time": (
        "reads python-can's VirtualBus internals (bus.queue) to count the cyclic frames"
    ),
    "test/simplecyclic_test.py::SimpleCyclicSendTaskTest::test_restart_perodic_tasks": (
        "reads python-can's VirtualBus internals (bus.queue) to drain the bus"
    ),
}


class SdistUnavailable(RuntimeError):
    """python-can's source distribution could neither be found in the cache nor downloaded."""


def python_can_version() -> str:
    """The installed python-can version."""
    return importlib.metadata.version("python-can")


def cache_dir() -> Path:
    """Where the source distribution and its unpacked tree are kept."""
    return Path(os.environ.get("POWERCTL_PYTHON_CAN_CACHE", str(DEFAULT_CACHE)))


def sdist_tree(version: str | None = None) -> Path:
    """The unpacked source tree of python-can ``version`` (downloaded with pip if missing)."""
    version = version or python_can_version()
    root = cache_dir()
    tree = root / f"python_can-{version}"
    if (tree / "test" / "back2back_test.py").is_file():
        return tree
    root.mkdir(parents=True, exist_ok=True)
    archive = root / f"python_can-{version}.tar.gz"
    if not archive.is_file():
        proc = subprocess.run(
            [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps",
             "--no-binary", ":all:", f"python-can=={version}", "-d", str(root)],
            capture_output=True, text=True, timeout=300, check=False,
        )
        if proc.returncode != 0 or not archive.is_file():
            lines = (proc.stderr or proc.stdout).strip().splitlines()
            raise SdistUnavailable(
                f"python-can {version} source distribution not downloadable with pip "
                f"({lines[-1] if lines else f'exit {proc.returncode}'})"
            )
    partial = root / f".unpack-{uuid.uuid4().hex}"
    with tarfile.open(archive) as tar:
        tar.extractall(partial, filter="data")
    shutil.rmtree(tree, ignore_errors=True)
    (partial / tree.name).rename(tree)
    shutil.rmtree(partial, ignore_errors=True)
    return tree


def pytest_command(
    tree: Path, only: list[str] | None = None, repeat: int = 1, back2back_repeat: int | None = None
) -> list[str]:
    """The pytest command line (run with ``cwd=tree``) for the chosen modules."""
    names = only or list(MODULES)
    unknown = sorted(set(names) - set(MODULES))
    if unknown:
        raise ValueError(
            f"unknown module(s) {', '.join(unknown)}; expected some of {', '.join(MODULES)}"
        )
    args = [sys.executable, "-m", "pytest", "-q", "-p", "tests.python_can_zenoh_plugin",
            "-p", "no:cacheprovider", "-c", str(tree / "tox.ini"), "--rootdir", str(tree),
            "-o", "addopts=", "--timeout=120", "--keep-duplicates", "-rs"]
    for name in names:
        path = MODULES[name]
        target = str(REPO / path) if path.startswith("tests/") else path
        times = back2back_repeat if (name == "back2back" and back2back_repeat) else repeat
        args += [target] * times
    for node in NOT_APPLICABLE:
        args += ["--deselect", node]
    return args


def environment() -> dict[str, str]:
    """The test run's environment: a private hub port and key prefix for every bus it opens."""
    port = free_port()
    prefix = f"pycan-{uuid.uuid4().hex[:8]}"
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(
            os.pathsep
        ),
        "POWERCTL_PYCAN_PORT": str(port),
        "POWERCTL_PYCAN_KEY_PREFIX": prefix,
        "CAN_CONFIG": f'{{"port": {port}, "key_prefix": "{prefix}"}}',
    }


def run(only: list[str] | None = None, repeat: int = 1,
        back2back_repeat: int | None = None) -> subprocess.CompletedProcess[str]:
    """Run the suite; the completed process carries pytest's output."""
    tree = sdist_tree()
    return subprocess.run(
        pytest_command(tree, only, repeat, back2back_repeat), cwd=tree, env=environment(),
        capture_output=True, text=True, check=False,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.python_can_suite", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", action="append", choices=list(MODULES), metavar="MODULE",
                   help=f"run only these modules (repeatable): {', '.join(MODULES)}")
    p.add_argument("--repeat", type=int, default=1, help="run each chosen module N times in a row")
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat {args.repeat}: expected a count of at least 1")
    try:
        tree = sdist_tree()
    except SdistUnavailable as exc:
        print(f"python_can_suite: {exc}", file=sys.stderr)
        return 2
    for node, reason in NOT_APPLICABLE.items():
        print(f"not applicable: {node}: {reason}")
    return subprocess.run(
        pytest_command(tree, args.only, args.repeat), cwd=tree, env=environment(), check=False
    ).returncode


if __name__ == "__main__":
    sys.exit(main())
