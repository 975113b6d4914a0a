"""What every ``powerctl`` command promises its user, in one place.

* Path arguments are typed (:class:`InputFile`, :class:`InputDir`, :class:`InputPath`,
  :class:`OutputFile`, :class:`OutputDir`) and checked by argparse before any work starts: a bad
  one gives one line naming the option, what was wrong and what was expected, and exit code 2.
* Result files (JSON, CSV, parameter files, plots, reports) are written through
  :func:`atomic_output` (or :func:`write_text_atomic`): a temporary file in the same folder,
  renamed over the target only when complete, so an error or Ctrl-C never leaves a truncated
  result. Streams (``run --record``, the simulator's ``can.log``) are not results: they are written
  as they go and stay readable after a kill.
* Exit codes: :data:`EXIT_OK`, :data:`EXIT_FAILED` (the command ran and found a failure),
  :data:`EXIT_BAD_INPUT`, :data:`EXIT_INTERRUPTED` (Ctrl-C).

Standard library only (plus python-can, already on the car, for the interface names), so the
controller's own commands use it without importing the offline tools.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, NoReturn

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

#: Suffixes python-can reads and writes as CAN logs (.mf4 needs python-can's asammdf extra).
CAN_LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4")


def one_line(text: object, limit: int = 400) -> str:
    """``text`` as one printable line: control characters and undecodable bytes escaped."""
    s = str(text)
    s = s.splitlines()[0] if s.strip() else s
    out = "".join(
        ch if ch.isprintable() and ch != "\ufffd"
        else "?" if ch == "\ufffd" else ch.encode("unicode_escape").decode("ascii")
        for ch in s
    )
    return out if len(out) <= limit else out[: limit - 1] + "…"


class OneLineParser(argparse.ArgumentParser):
    """argparse with its usage errors on one line, as every other error:
    ``powerctl: error: argument --out: … (see powerctl fit battery --help)``. ``program`` is
    the name the errors start with (``powerctl``, also in every subcommand's parser; a
    stand-alone tool passes its own)."""

    def __init__(self, *args: Any, program: str = "powerctl", **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.program = program

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.program}: error: {one_line(message)} (see {self.prog}"
                                  " --help)\n")


def _a(what: str) -> str:
    """``what`` with its indefinite article."""
    return ("an " if what[:1].lower() in "aeiou" else "a ") + what


def _suffix_text(suffixes: tuple[str, ...]) -> str:
    return ", ".join(suffixes)


class _PathType:
    """Base of the path argument types: ``type=InputFile(".csv")`` in ``add_argument``."""

    kind = "path"

    def __init__(self, *suffixes: str, what: str | None = None) -> None:
        self.suffixes = tuple(s.lower() for s in suffixes)
        #: what the file is, for the messages (e.g. "log file"; default: file / directory)
        self.what = what or self.kind

    def __repr__(self) -> str:  # argparse names the type in some messages
        return self.kind

    def _check_suffix(self, p: Path) -> None:
        if self.suffixes and p.suffix.lower() not in self.suffixes:
            got = f"'{p.suffix}'" if p.suffix else "no suffix"
            raise argparse.ArgumentTypeError(
                f"{p}: {got}, expected {_a(self.what)} ending in {_suffix_text(self.suffixes)}")

    def __call__(self, value: str) -> str:
        """Check ``value``; return it unchanged (the commands take paths as strings)."""
        if not value:
            raise argparse.ArgumentTypeError(f"empty path, expected {_a(self.what)}")
        self.check(Path(value))
        return value

    def check(self, p: Path) -> Path:
        raise NotImplementedError


class InputFile(_PathType):
    """An existing, non-empty regular file (with one of ``suffixes``, if given)."""

    kind = "file"

    def check(self, p: Path) -> Path:
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{p}: is a directory, expected {_a(self.what)}")
        if not p.exists():
            raise argparse.ArgumentTypeError(f"{p}: file not found (expected {_a(self.what)})")
        self._check_suffix(p)
        if not os.access(p, os.R_OK):
            raise argparse.ArgumentTypeError(f"{p}: not readable")
        if p.stat().st_size == 0:
            raise argparse.ArgumentTypeError(f"{p}: empty (0 bytes), expected {_a(self.what)}")
        return p


class InputDir(_PathType):
    """An existing directory."""

    kind = "directory"

    def check(self, p: Path) -> Path:
        if not p.exists():
            raise argparse.ArgumentTypeError(f"{p}: directory not found (expected"
                                             f" {_a(self.what)})")
        if not p.is_dir():
            raise argparse.ArgumentTypeError(f"{p}: is a file, expected {_a(self.what)}")
        return p


class InputPath(_PathType):
    """An existing directory, or a non-empty file with one of ``suffixes``."""

    kind = "file or directory"

    def check(self, p: Path) -> Path:
        if p.is_dir():
            return p
        return InputFile(*self.suffixes, what=self.what).check(p)


def _writable_dir(p: Path, what: str) -> None:
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"{what}: folder {p} does not exist")
    if not os.access(p, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{what}: folder {p} is not writable")


class OutputFile(_PathType):
    """A file to write: not a directory, its folder exists and is writable, known suffix."""

    kind = "file"

    def check(self, p: Path) -> Path:
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{p}: is a directory, expected {_a(self.what)} name")
        self._check_suffix(p)
        _writable_dir(p.parent if str(p.parent) else Path("."), str(p))
        if p.exists() and not os.access(p, os.W_OK):
            raise argparse.ArgumentTypeError(f"{p}: exists and is not writable")
        return p


class OutputDir(_PathType):
    """A directory to write into (created): not a file; its nearest existing folder writable."""

    kind = "directory"

    def check(self, p: Path) -> Path:
        if p.exists() and not p.is_dir():
            raise argparse.ArgumentTypeError(f"{p}: is a file, expected {_a(self.what)}")
        probe = p
        while not probe.exists():
            if probe.parent == probe:
                break
            probe = probe.parent
        if not probe.is_dir():
            raise argparse.ArgumentTypeError(f"{p}: {probe} is a file, cannot create a folder"
                                             " under it")
        _writable_dir(probe, str(p))
        return p


def can_interface(value: str) -> str:
    """A python-can interface name (``type=`` of ``--interface``); one line if unknown."""
    from can.interfaces import VALID_INTERFACES

    if value not in VALID_INTERFACES:
        raise argparse.ArgumentTypeError(
            f"unknown python-can interface {value!r}, expected one of"
            f" {', '.join(sorted(VALID_INTERFACES))}")
    return value


def key_value(value: str) -> tuple[str, str]:
    """``KEY=VALUE`` (``type=`` of a repeatable option); one line if the ``=`` or the key is
    missing."""
    key, sep, rest = value.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{value!r}: expected KEY=VALUE, e.g. port=17500")
    return key.strip(), rest


def positive_float(value: str) -> float:
    """A finite number > 0 (``type=`` of durations, factors, periods)."""
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r}: expected a number") from None
    if not (x > 0.0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"{value}: expected a finite number > 0")
    return x


def positive_int(value: str) -> int:
    """An integer >= 1 (``type=`` of counts)."""
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r}: expected a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected a whole number >= 1")
    return n


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def read_text(path: str | Path, what: str, error: type[Exception]) -> str:
    """The UTF-8 text of ``path``; ``error`` with one line if it cannot be read or decoded."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{what} {p}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise error(f"{what} {p}: not UTF-8 text (binary or another encoding)") from None


def options_given(args: argparse.Namespace, *dests: str) -> list[str]:
    """The options among ``dests`` that were given (default None or False: not given), as
    ``--option`` words, for refusing options that do not apply."""
    return ["--" + d.replace("_", "-") for d in dests if getattr(args, d) not in (None, False, [])]


def _temporary_beside(path: Path, binary: bool) -> tuple[IO[Any], Path]:
    # the real suffix stays last, so writers that choose a format by suffix (matplotlib,
    # python-can) see the target's
    fd, name = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".",
                                prefix=f".{path.stem}.", suffix=f".partial{path.suffix}")
    os.chmod(name, 0o666 & ~_umask())  # the permissions of a file opened for writing
    if binary:
        return os.fdopen(fd, "wb"), Path(name)
    return os.fdopen(fd, "w", encoding="utf-8", newline=""), Path(name)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; renamed over ``path`` when the block ends
    without an exception, removed otherwise (an error or Ctrl-C leaves no truncated result)."""
    target = Path(path)
    handle, tmp = _temporary_beside(target, binary=True)
    handle.close()
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_output(path: str | Path, binary: bool = False) -> Iterator[IO[Any]]:
    """An open file (text: UTF-8, newline as written) whose content replaces ``path`` atomically
    when the block ends without an exception; nothing is left behind otherwise."""
    target = Path(path)
    handle, tmp = _temporary_beside(target, binary)
    try:
        with handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_output`)."""
    with atomic_output(path) as f:
        f.write(text)


def ignore_interrupt_in_worker() -> None:
    """Initializer of worker processes: Ctrl-C is the parent's to handle (no worker tracebacks);
    the parent terminates its pool."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, after the command saved what it had (the message says what and where)."""


def forget_escaped_interrupt() -> None:
    """Let a handled Ctrl-C end the process with the code the command returned.

    CPython remembers a KeyboardInterrupt that escaped code it ran from source text (``exec`` or
    ``eval`` of a string, as dataclass and namedtuple creation do while a module is imported) and,
    under ``python -m``, ends the process by SIGINT at exit although the program caught the
    interrupt and returned its own code. Running source text again clears that memory.
    """
    exec("pass")


def report_interrupted(detail: str = "", prog: str = "powerctl") -> int:
    """The one line printed on Ctrl-C; returns :data:`EXIT_INTERRUPTED`."""
    print(f"{prog}: interrupted" + (f"; {one_line(detail)}" if detail else ""), file=sys.stderr)
    forget_escaped_interrupt()
    return EXIT_INTERRUPTED
