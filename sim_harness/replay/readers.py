"""Log readers: everything python-can reads, plus the millisecond text trace of the Align AR23 car.

A reader yields :class:`can.Message` in file order. A malformed line or a truncated file raises
:class:`DataError` naming the file and where, never a traceback.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from pathlib import Path
from typing import TypeVar

import can

from controller.cli_contract import CAN_LOG_SUFFIXES, one_line
from controller.errors import DataError
from sim_harness.replay.candump import RawFrame, read_candump

#: Suffixes python-can reads (``can.LogReader``); .mf4 needs python-can's optional asammdf extra.
PYTHON_CAN_SUFFIXES = CAN_LOG_SUFFIXES

T = TypeVar("T")

_MS_TRACE = re.compile(
    r"^\s*\(?\s*(?P<t>[0-9]+(?:\.[0-9]*)?)\s*\)?\s+"
    r"(?P<id>[0-9A-Fa-f]{1,8})#(?P<data>[0-9A-Fa-f]*)\s*$"
)


def is_ms_text_trace(path: Path) -> bool:
    """Whether ``path`` is an Align-style ``t ID#HEX`` trace (t in ms) rather than a PCAN .trc."""
    try:
        with path.open("r", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.strip():
                    return bool(_MS_TRACE.match(line))
    except OSError:
        return False
    return False


def ms_trace_frames(path: Path, time_scale_s: float = 1e-3) -> Iterator[RawFrame]:
    """``(t, id, extended, data)`` of a ``t ID#HEXDATA`` (or ``(t) ID#HEXDATA``) trace.

    t × ``time_scale_s`` = seconds. A malformed line raises DataError naming file and line.
    """
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                stamp, frame = parts
                ident, sep, payload = frame.partition("#")
                if not sep or not 1 <= len(ident) <= 8 or len(payload) > 16:
                    raise ValueError
                t = float(stamp.strip("()"))
                arb = int(ident, 16)
                data = bytes.fromhex(payload)
            except ValueError:
                raise DataError(
                    f"{path}:{lineno}: not a 't ID#HEXDATA' frame line"
                    f" (got '{one_line(line.strip()[:60])}')"
                ) from None
            yield t * time_scale_s, arb, arb > 0x7FF or len(ident) == 8, data


def read_ms_text_trace(path: Path, time_scale_s: float = 1e-3) -> Iterator[can.Message]:
    """Frames of a ``t ID#HEXDATA`` (or ``(t) ID#HEXDATA``) trace as :class:`can.Message`."""
    for t, arb, ext, data in ms_trace_frames(path, time_scale_s):
        yield can.Message(timestamp=t, arbitration_id=arb, is_extended_id=ext, data=data)


def _checked_path(path: str | Path) -> Path:
    """``path`` as a readable CAN log, or a one-line DataError (missing, a directory, unknown
    suffix)."""
    p = Path(path)
    if p.is_dir():
        raise DataError(f"{p}: is a directory, expected a CAN log file")
    if not p.is_file():
        raise DataError(f"{p}: log file not found")
    if p.suffix.lower() not in PYTHON_CAN_SUFFIXES:
        raise DataError(
            f"{p}: unsupported log format '{p.suffix}' (expected one of"
            f" {', '.join(PYTHON_CAN_SUFFIXES)})"
        )
    return p


def _nonempty(p: Path, frames: Iterator[T]) -> Iterator[T]:
    """``frames`` with its first item read now: an empty or junk log fails at the call, before
    any output is written (a malformed first line raises the reader's DataError)."""
    first = next(frames, None)
    if first is None:
        raise DataError(
            f"{p}: no CAN frames in the file (expected a CAN log: {', '.join(PYTHON_CAN_SUFFIXES)})"
        )
    return itertools.chain((first,), frames)


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Frames of any supported log, chosen by suffix (and content for .trc).

    A missing, empty or unreadable log raises DataError here, at the call."""
    p = _checked_path(path)
    if p.suffix.lower() == ".trc" and is_ms_text_trace(p):
        return _nonempty(p, read_ms_text_trace(p))
    return _nonempty(p, _python_can_messages(p))


def _python_can_messages(p: Path) -> Iterator[can.Message]:
    suffix = p.suffix.lower()
    n = 0
    try:
        with can.LogReader(str(p)) as reader:  # closed on error or early stop as well
            for msg in reader:
                n += 1
                yield msg
    except DataError:
        raise
    except ImportError as exc:
        raise DataError(f"{p}: cannot read '{suffix}' logs here ({exc})") from None
    except Exception as exc:  # python-can raises many types on malformed input
        raise DataError(_unreadable(p, n, exc)) from None


#: What a log of each suffix python-can reads must hold (named in its errors).
EXPECTED_FORMAT = {
    ".csv": "python-can's CSV log: the header 'timestamp,arbitration_id,extended,remote,error,"
            "dlc,data', then one frame a row",
    ".asc": "a Vector ASC text log",
    ".trc": "a PCAN trace or a 't ID#HEXDATA' millisecond trace",
    ".blf": "a Vector BLF binary log",
    ".mf4": "an ASAM MDF4 bus log",
}


def _unreadable(p: Path, frames_read: int, exc: Exception) -> str:
    """The one-line error of a log python-can could not read: file:line where it is known (a
    byte that is not text; the CSV row after the last frame read), the format expected, and
    what was wrong, without the reader's internals."""
    expected = EXPECTED_FORMAT.get(p.suffix.lower(), "a CAN log")
    if isinstance(exc, UnicodeDecodeError):
        where = f"{p}:{_first_undecodable_line(p)}" if p.suffix.lower() != ".blf" else str(p)
        return f"{where}: not text (a byte that is not UTF-8); expected {expected}"
    if p.suffix.lower() == ".csv":
        line = frames_read + 2  # the header, then one frame a row
        return f"{p}:{line}: not a frame row (got '{_line_text(p, line)}'); expected {expected}"
    detail = one_line(exc) if str(exc) else type(exc).__name__
    return (f"{p}: unreadable after {frames_read} frames ({detail[:80]}); expected {expected}")


def _line_text(p: Path, lineno: int) -> str:
    """Line ``lineno`` of the text file ``p``, shortened to 60 characters."""
    with p.open("r", encoding="utf-8", errors="replace") as f:
        line = next(itertools.islice(f, lineno - 1, None), "")
    return one_line(line.strip()[:60])


def _first_undecodable_line(p: Path) -> int:
    """The number of the first line of ``p`` that is not UTF-8 (0 when every line is)."""
    with p.open("rb") as f:
        for lineno, raw in enumerate(f, 1):
            try:
                raw.decode("utf-8")
            except UnicodeDecodeError:
                return lineno
    return 0


def read_frames(path: str | Path) -> Iterator[RawFrame]:
    """``(timestamp_s, arbitration_id, is_extended, data)`` of every data frame of a log.

    candump ``.log`` files take the fast reader (no generator layer per frame); other formats go
    through python-can. Error and remote frames carry no signal values and are left out. A
    missing, empty or junk log raises DataError here, at the call.
    """
    p = _checked_path(path)
    suffix = p.suffix.lower()
    if suffix == ".log":
        return _nonempty(p, read_candump(p))
    if suffix == ".trc" and is_ms_text_trace(p):
        return _nonempty(p, ms_trace_frames(p))
    return _nonempty(p, _message_frames(p))


def _message_frames(p: Path) -> Iterator[RawFrame]:
    for msg in _python_can_messages(p):
        if not (msg.is_error_frame or msg.is_remote_frame):
            yield msg.timestamp, msg.arbitration_id, msg.is_extended_id, bytes(msg.data)
