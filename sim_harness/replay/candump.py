"""Fast candump (``candump -L`` / python-can ``.log``) reading and writing for long replays.

python-can's reader and writer are general (≈ 10 µs a line here); a 30-minute endurance log has
millions of lines. These do the same format with plain string operations: the writer's output is
byte-identical to python-can's ``CanutilsLogWriter`` for classic CAN frames (a test checks), and
the reader yields ``(timestamp_s, arbitration_id, is_extended, data)`` tuples without building a
``can.Message`` per frame.

Speed (the endurance log, 1.44 M lines): the reader reads the file in 1 MB blocks of lines,
parses a timestamp once per distinct stamp (a tick's frames share one) and an identifier once
per distinct ID; ``bytes.fromhex`` is the only per-line parse (remote, FD and malformed payloads
fail it and take the careful path). The writer formats a timestamp once per distinct value, keeps
the ``" channel ID#"`` head and the ``" R"``/``" T"`` tail per (ID, direction, channel), and writes
in blocks of lines.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TextIO

import can

from controller.cli_contract import one_line
from controller.errors import DataError

RawFrame = tuple[float, int, bool, bytes]

_CAN_ERR_FLAG = 0x20000000
#: Lines read per block (bytes hint of ``readlines``) and lines buffered per write.
_READ_HINT_BYTES = 1 << 20
_WRITE_LINES = 2048
#: Distinct identifier fields remembered by the reader (cleared when full).
_MAX_IDENTS = 4096


def _bad_line(path: Path, lineno: int, line: str) -> DataError:
    return DataError(
        f"{path}:{lineno}: not a candump frame line '(time) channel ID#DATA'"
        f" (got '{one_line(line.strip()[:60])}')"
    )


def _parse_ident(ident: str) -> tuple[int, bool, bool]:
    """(arbitration ID, extended, error frame) of an ID field; ValueError if not hex."""
    arb = int(ident, 16)
    if arb < 0:
        raise ValueError(ident)
    ext = len(ident) == 8
    return arb, ext, bool(arb & _CAN_ERR_FLAG) and ext


def _parse_payload(payload: str) -> bytes | None:
    """Data of a payload field that ``bytes.fromhex`` refused: None for a remote frame, the
    data of a CAN FD payload (``#<flags><data>``); ValueError otherwise."""
    if payload[:1] in ("R", "r"):
        return None
    if payload.startswith("#"):
        return bytes.fromhex(payload[2:])
    raise ValueError(payload)


def read_candump(path: str | Path) -> Iterator[RawFrame]:
    """Frames of a candump log; a malformed line raises DataError naming file and line.

    Error frames and remote frames are skipped (they carry no signal values); CAN FD lines
    (``ID##<flags><data>``) are read with their data. A last line cut off before its newline
    (a recording killed while writing) ends the log: the frames before it are the recording.
    """
    p = Path(path)
    fromhex = bytes.fromhex
    idents: dict[str, tuple[int, bool, bool]] = {}
    last_stamp = ""
    ts = 0.0
    base = 0  # lines before the current block
    with p.open("r", encoding="ascii", errors="replace") as f:
        while True:
            lines = f.readlines(_READ_HINT_BYTES)
            if not lines:
                return
            for line in lines:
                parts = line.split()
                if not parts:
                    continue  # blank
                try:
                    stamp = parts[0]
                    if stamp != last_stamp:  # (a stamp equal to the last one is valid)
                        if stamp[0] == "#":
                            continue  # comment
                        if stamp[0] != "(" or stamp[-1] != ")":
                            raise ValueError(stamp)
                        ts = float(stamp[1:-1])
                        last_stamp = stamp
                    ident, sep, payload = parts[2].partition("#")
                    hit = idents.get(ident)
                    if hit is None:
                        if len(idents) >= _MAX_IDENTS:
                            idents.clear()
                        hit = idents[ident] = _parse_ident(ident)
                    if not sep:
                        raise ValueError(parts[2])
                    arb, ext, error_frame = hit
                    if error_frame:
                        continue
                    try:
                        data = fromhex(payload)
                    except ValueError:
                        fd = _parse_payload(payload)
                        if fd is None:
                            continue  # remote frame
                        data = fd
                except (ValueError, IndexError):
                    if line is lines[-1] and not line.endswith("\n") and not f.read(1):
                        return  # cut off mid-line at the end of the file
                    # a malformed line fails here the first time it occurs, so index() finds it
                    raise _bad_line(p, base + lines.index(line) + 1, line) from None
                yield ts, arb, ext, data
            base += len(lines)


class CandumpWriter:
    """Writes frames in python-can's candump format (same bytes as ``CanutilsLogWriter``)."""

    def __init__(self, path: str | Path, channel: str = "vcan0") -> None:
        self.path = Path(path)
        self._file: TextIO = self.path.open("w", encoding="ascii")
        self.channel = channel
        #: python-can's floor: a timestamp below the first frame's is written as the first's.
        self._first_ts: float | None = None
        self._stamp_ts: float | None = None
        self._stamp_value = 0.0
        self._stamp = ""
        #: (id, extended, is_rx, channel) -> (" channel ID#", " R\n" or " T\n")
        self._heads: dict[tuple[int, bool, bool, object], tuple[str, str]] = {}
        self._buf: list[str] = []

    def on_message_received(self, msg: can.Message) -> None:
        """Write one frame; like python-can's writer, a timestamp below the first frame's is
        written as the first frame's."""
        self.write_messages((msg,))

    def write_frames(self, ts: float, frames: Iterable[tuple[int, bool, bytes | bytearray]],
                     is_rx: bool = True) -> None:
        """Write classic data frames ``(arbitration_id, is_extended, data)`` stamped ``ts``
        (the writer's default channel), in order."""
        if ts != self._stamp_ts:
            self._set_stamp(ts)
        stamp = self._stamp
        heads = self._heads
        buf = self._buf
        for arb, ext, data in frames:
            key = (arb, ext, is_rx, None)
            head = heads.get(key) or self._head(key)
            buf.append(f"{stamp}{head[0]}{data.hex().upper()}{head[1]}")
        self._write_if_full()

    def write_messages(self, messages: Iterable[can.Message]) -> None:
        """Write each message's line, in order (remote, error and FD frames as python-can writes
        them; a timestamp below the first frame's is written as the first frame's)."""
        heads = self._heads
        buf = self._buf
        for msg in messages:
            ts = msg.timestamp
            if ts != self._stamp_ts or ts is None:
                self._set_stamp(ts)
            if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
                buf.append(_python_can_line(msg, self._stamp_value, self._channel(msg.channel)))
                continue
            key = (msg.arbitration_id, msg.is_extended_id, msg.is_rx, msg.channel)
            head = heads.get(key) or self._head(key)
            buf.append(f"{self._stamp}{head[0]}{msg.data.hex().upper()}{head[1]}")
        self._write_if_full()

    def _write_if_full(self) -> None:
        """Write the buffered lines out once there are enough of them, as one block of whole
        lines (flushed: a process killed between blocks leaves a file of whole lines)."""
        buf = self._buf
        if len(buf) >= _WRITE_LINES:
            self._file.write("".join(buf))
            self._file.flush()
            buf.clear()

    def _set_stamp(self, ts: float | None) -> None:
        first = self._first_ts
        if first is None:
            first = self._first_ts = ts or 0.0
        self._stamp_ts = ts
        value = first if ts is None or ts < first else ts
        self._stamp_value = value
        self._stamp = f"({value:f}) "

    def _channel(self, ch: object) -> str:
        if ch is None:
            ch = self.channel
        if isinstance(ch, int) or (isinstance(ch, str) and ch.isdigit()):
            ch = f"can{ch}"
        return str(ch)

    def _head(self, key: tuple[int, bool, bool, object]) -> tuple[str, str]:
        arb, ext, rx, ch = key
        name = self._channel(ch)
        head = (f"{name} {arb:08X}#" if ext else f"{name} {arb:03X}#", " R\n" if rx else " T\n")
        self._heads[key] = head
        return head

    def stop(self) -> None:
        """Flush and close."""
        if not self._file.closed:
            self._file.write("".join(self._buf))
            self._buf.clear()
            self._file.close()

    def __del__(self) -> None:
        # lines are buffered here, not only in the file object: a writer dropped without
        # stop() still writes them, as a dropped file object flushes its buffer
        file = getattr(self, "_file", None)
        if file is not None and not file.closed:
            self.stop()

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _python_can_line(msg: can.Message, ts: float, channel: str) -> str:
    """The rare frame kinds: let python-can's writer format them."""
    import io

    buf = io.StringIO()
    writer = can.io.CanutilsLogWriter(buf, channel=channel)
    copy = can.Message(
        timestamp=ts,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        data=msg.data,
        is_rx=msg.is_rx,
        channel=channel,
    )
    writer.on_message_received(copy)
    return buf.getvalue()
