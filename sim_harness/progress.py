"""Progress of long offline work (fit, validate, diagnose, sim, replay, bench, compile), one way.

Bars are tqdm's, on stderr: shown on a terminal, off when stderr is piped or redirected (tqdm's
``disable=None``) and off with ``--quiet`` (:func:`set_quiet`; inherited by worker processes
through the environment). Never used by ``controller/`` (the car prints no progress).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

from tqdm import tqdm

T = TypeVar("T")

#: Set by :func:`set_quiet`; read by every bar (also in worker processes).
QUIET_ENV = "POWERCTL_QUIET"


def add_quiet_option(parser: argparse.ArgumentParser, also: str = "") -> None:
    """The ``--quiet`` option of a long command (``also``: what else it silences)."""
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bars" + (f"; {also}" if also else ""))


def set_quiet(quiet: bool) -> None:
    """Silence (or allow) every progress bar of this process and the workers it starts."""
    if quiet:
        os.environ[QUIET_ENV] = "1"
    else:
        os.environ.pop(QUIET_ENV, None)


def is_quiet() -> bool:
    """Whether progress is silenced (``--quiet``)."""
    return os.environ.get(QUIET_ENV) == "1"


def bar(iterable: Iterable[T] | None = None, *, desc: str, total: float | None = None,
        unit: str = "it", **kwargs: Any) -> tqdm[T]:
    """A progress bar on stderr (``with bar(...) as b: b.update(n)`` or ``for x in bar(it)``)."""
    disable: bool | None = True if is_quiet() else None  # None: off when not a terminal
    return tqdm(iterable, desc=desc, total=total, unit=unit, disable=disable, file=sys.stderr,
                leave=False, dynamic_ncols=True, **kwargs)


def track(iterable: Iterable[T], *, desc: str, total: float | None = None,
          unit: str = "it") -> Iterator[T]:
    """``iterable``, with a bar of how many items have been taken."""
    with bar(iterable, desc=desc, total=total, unit=unit) as b:
        yield from b


def note(line: str) -> None:
    """A progress line (a stage starting or done): on a terminal and not quiet, else nothing."""
    if not is_quiet() and sys.stderr.isatty():
        tqdm.write(line, file=sys.stderr)
