"""Progress of long offline work (fit, validate, diagnose, sim, replay, bench, compile), one way.

Bars are tqdm's, on stderr: shown on a terminal, off when stderr is piped or redirected (tqdm's
``disable=None``) and off with ``--quiet`` (:func:`set_quiet`; inherited by worker processes
through the environment). tqdm comes with the ``offline`` extra and is imported only when a bar is
made; without it (the car's install) every bar is silent. Never used by ``controller/`` (the car
prints no progress).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from tqdm import tqdm

T = TypeVar("T")

#: Set by :func:`set_quiet`; read by every bar (also in worker processes).
QUIET_ENV = "POWERCTL_QUIET"


class _SilentBar:
    """What :func:`bar` gives without tqdm (the car's install): iterates, counts, prints nothing
    but :meth:`write`."""

    disable = True

    def __init__(self, iterable: Iterable[Any] | None = None, **_: Any) -> None:
        self.iterable = iterable

    def __iter__(self) -> Iterator[Any]:
        return iter(self.iterable or ())

    def __enter__(self) -> _SilentBar:
        return self

    def __exit__(self, *_: object) -> None:
        return None

    def update(self, n: float = 1) -> None:
        """Nothing to draw."""

    def close(self) -> None:
        """Nothing to close."""

    @staticmethod
    def write(line: str, file: Any = None) -> None:
        print(line, file=file or sys.stderr)


def _bar_class() -> Any:
    """tqdm's bar class, or :class:`_SilentBar` when tqdm (the ``offline`` extra) is missing."""
    try:
        from tqdm import tqdm
    except ImportError:
        return _SilentBar
    return tqdm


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
    bar_class = _bar_class()
    if bar_class is _SilentBar:
        disable = True
    return bar_class(iterable, desc=desc, total=total, unit=unit, disable=disable, file=sys.stderr,
                leave=False, dynamic_ncols=True, **kwargs)


def track(iterable: Iterable[T], *, desc: str, total: float | None = None,
          unit: str = "it") -> Iterator[T]:
    """``iterable``, with a bar of how many items have been taken."""
    with bar(iterable, desc=desc, total=total, unit=unit) as b:
        yield from b


def note(line: str) -> None:
    """A progress line (a stage starting or done): on a terminal and not quiet, else nothing."""
    if not is_quiet() and sys.stderr.isatty():
        _bar_class().write(line, file=sys.stderr)


@contextmanager
def items(total: int, *, desc: str, unit: str = "it") -> Iterator[Callable[[str], None]]:
    """Yield ``done(line)``: call it once per finished item with a line about it ("" for none);
    on a terminal and not quiet the line is printed above a bar of ``total`` items."""
    with bar(desc=desc, total=total, unit=unit) as b:
        def done(line: str) -> None:
            if line and not b.disable:
                b.write(line, file=sys.stderr)
            b.update(1)

        yield done
