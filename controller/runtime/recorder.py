"""Recording of every received and sent frame, written by a background thread.

The control thread only appends ``(timestamp, id, extended, data, is_rx)`` tuples to a deque (no
I/O, no logging on the hot path); the writer thread turns them into python-can messages for a
writer chosen by file suffix (``can.Logger``: .log candump, .asc, .blf, .trc, .csv, .mf4 with the
``mf4`` extra ...), flushing every ``flush_interval_s``. An ``.mf4`` recording (ASAM MDF4) is
complete once closed (asammdf writes the file at the end); the text formats are readable while
they grow. Rotation starts a new numbered file past ``rotate_max_bytes``.
Nothing queued is dropped: :meth:`close` writes what is left, then flushes and closes.
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
from pathlib import Path
from typing import Any

import can

from controller.errors import InputError

#: Formats that need an optional package, and the extra of this project that installs it.
OPTIONAL_FORMATS = {".mf4": ("ASAM MDF4", "asammdf", "mf4")}


def open_log_writer(path: Path, shown: Path | None = None) -> Any:
    """python-can's writer for ``path``'s suffix; a one-line InputError (naming ``shown``, the
    file the user asked for, where ``path`` is a temporary one beside it) when the format needs an
    optional package that is not installed (MF4: asammdf, ``pip install 'powerctl[mf4]'``)."""
    try:
        return can.Logger(str(path))
    except ImportError:
        known = OPTIONAL_FORMATS.get(path.suffix.lower())
        if known is None:
            raise
        name, package, extra = known
        raise InputError(f"{shown or path}: writing {name} ({path.suffix}) needs the optional "
                         f"{package} package (pip install 'powerctl[{extra}]')") from None


class FrameRecorder:
    """Non-blocking frame recorder (see the module docstring)."""

    def __init__(
        self,
        path: str | Path,
        flush_interval_s: float = 1.0,
        rotate_max_bytes: int = 0,
        channel: str = "can0",
    ) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self.rotate_max_bytes = rotate_max_bytes
        self.channel = channel
        self._queue: collections.deque[tuple[float, int, bool, bytes, bool]] = collections.deque()
        self._wake = threading.Event()
        self._stop = False
        self._part = 0
        self.written = 0
        self.files: list[Path] = []
        self._writer: Any = self._open(self.path)
        self._thread = threading.Thread(target=self._run, name="powerctl-recorder", daemon=True)
        self._thread.start()

    def _open(self, path: Path) -> Any:
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = open_log_writer(path)
        self.files.append(path)
        return writer

    def record(self, msg: can.Message, is_rx: bool) -> None:
        """Queue one frame (called from the control thread; O(1), no I/O)."""
        self._queue.append(
            (msg.timestamp, msg.arbitration_id, msg.is_extended_id, bytes(msg.data), is_rx)
        )

    def _drain(self) -> None:
        q = self._queue
        writer = self._writer
        while q:
            ts, arb, ext, data, is_rx = q.popleft()
            writer.on_message_received(
                can.Message(
                    timestamp=ts,
                    arbitration_id=arb,
                    is_extended_id=ext,
                    data=data,
                    is_rx=is_rx,
                    channel=self.channel,
                )
            )
            self.written += 1
        self._flush()
        if self.rotate_max_bytes and self._size() > self.rotate_max_bytes:
            self._rotate()

    def _flush(self) -> None:
        file = getattr(self._writer, "file", None)
        if file is not None and not file.closed:
            file.flush()
            with contextlib.suppress(OSError, ValueError):
                os.fsync(file.fileno())

    def _size(self) -> int:
        try:
            return self.files[-1].stat().st_size
        except OSError:
            return 0

    def _rotate(self) -> None:
        self._writer.stop()
        self._part += 1
        stem, suffix = self.path.stem, self.path.suffix
        self._writer = self._open(self.path.with_name(f"{stem}.{self._part:03d}{suffix}"))

    def _run(self) -> None:
        while not self._stop:
            self._wake.wait(self.flush_interval_s)
            self._wake.clear()
            self._drain()

    def close(self) -> None:
        """Write everything queued, flush and close (idempotent)."""
        if self._stop:
            return
        self._stop = True
        self._wake.set()
        self._thread.join(timeout=10.0)
        self._drain()
        self._writer.stop()
