"""One set-up's outputs on one log: every published signal tick by tick, captured and stored.

:class:`OutputCapture` is the replay's per-tick sink: it appends each sent frame's payload to a
buffer per frame ID (no decoding while the controller runs). :meth:`OutputCapture.finish`
decodes them in bulk into :class:`RunOutputs`: per signal the ticks where its published value
changed and the new values (a frame not sent on a tick keeps the value last sent, as a receiver
sees it).

Stored as a zip of ``.npy`` arrays and a ``meta.json`` with fixed timestamps: the same outputs give
the same bytes. :attr:`RunOutputs.sha256` hashes the uncompressed entries.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from controller.errors import DataError
from sim_harness.resim.signals import SignalSpec, decode_column

OUTPUTS_FORMAT = "powerctl.resim.outputs/1"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class OutputCapture:
    """Collects the payload of every frame the controller sends, per frame ID and tick."""

    def __init__(self, specs: Sequence[SignalSpec]) -> None:
        self.ticks = 0
        self._lengths = {s.frame_id: s.frame_length for s in specs}
        self._frames: dict[int, tuple[array[int], bytearray]] = {
            fid: (array("I"), bytearray()) for fid in self._lengths}

    def on_tick_outputs(self, messages: list[can.Message]) -> None:
        """The replay's ``on_tick_outputs`` sink: one call per tick with the frames sent."""
        k = self.ticks
        frames = self._frames
        for msg in messages:
            col = frames.get(msg.arbitration_id)
            if col is not None:
                col[0].append(k)
                col[1].extend(msg.data)
        self.ticks = k + 1

    def finish(self, specs: Sequence[SignalSpec], period_s: float,
               counts: dict[str, int]) -> RunOutputs:
        """Decode everything captured into the published signals' change points."""
        changes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for spec in specs:
            ticks_raw, payload = self._frames[spec.frame_id]
            ticks = np.frombuffer(ticks_raw, dtype=np.uint32) if len(ticks_raw) else np.zeros(
                0, dtype=np.uint32)
            if len(payload) != len(ticks) * spec.frame_length:
                raise DataError(f"frame {spec.message} was sent with a length other than"
                                f" {spec.frame_length} bytes")
            data = np.frombuffer(bytes(payload), dtype=np.uint8).reshape(len(ticks),
                                                                         spec.frame_length)
            values = decode_column(spec, data)
            keep = np.ones(len(values), dtype=bool)
            keep[1:] = values[1:] != values[:-1]
            changes[spec.key] = (ticks[keep].astype("<u4"), values[keep].astype("<f8"))
        meta = {
            "format": OUTPUTS_FORMAT,
            "ticks": self.ticks,
            "period_s": period_s,
            "counts": dict(sorted(counts.items())),
            "signals": {s.key: {"message": s.message, "unit": s.unit,
                                "choices": {str(k): v for k, v in s.choices} or None}
                        for s in specs},
        }
        return RunOutputs(meta, changes)


@dataclass
class RunOutputs:
    """Published signals of one run: ``meta`` (ticks, period, frame counts, signal units and
    value tables) and per signal (ticks where the value changed, the values)."""

    meta: dict[str, Any]
    changes: dict[str, tuple[np.ndarray, np.ndarray]]

    @property
    def ticks(self) -> int:
        """Ticks the controller ran."""
        return int(self.meta["ticks"])

    @property
    def period_s(self) -> float:
        """Control period [s]."""
        return float(self.meta["period_s"])

    def held(self, key: str) -> np.ndarray:
        """The published value of ``key`` at every tick (NaN before it was first sent)."""
        ticks, values = self.changes[key]
        out = np.full(self.ticks, np.nan)
        if len(ticks):
            lengths = np.diff(np.append(ticks.astype(np.int64), self.ticks))
            out[int(ticks[0]):] = np.repeat(values, lengths)
        return out

    def _entries(self) -> list[tuple[str, bytes]]:
        entries = [("meta.json", json.dumps(self.meta, sort_keys=True, indent=1).encode())]
        for key in sorted(self.changes):
            for part, arr in zip(("ticks", "values"), self.changes[key], strict=True):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
                entries.append((f"{key}.{part}.npy", buf.getvalue()))
        return entries

    @property
    def sha256(self) -> str:
        """Content hash of the outputs (the uncompressed entries, in order)."""
        digest = hashlib.sha256()
        for name, payload in self._entries():
            digest.update(f"{name}\0{len(payload)}\0".encode())
            digest.update(payload)
        return digest.hexdigest()

    def to_bytes(self) -> bytes:
        """The outputs file: a zip with fixed timestamps (same outputs, same bytes)."""
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            for name, payload in self._entries():
                info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, payload, compresslevel=6)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes, source: str) -> RunOutputs:
        """Read an outputs file; a file that is not one raises DataError naming ``source``."""
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as zf:
                meta = json.loads(zf.read("meta.json"))
                if not isinstance(meta, dict) or meta.get("format") != OUTPUTS_FORMAT:
                    raise ValueError(f"not {OUTPUTS_FORMAT}")
                changes = {}
                for key in meta["signals"]:
                    ticks = np.lib.format.read_array(io.BytesIO(zf.read(f"{key}.ticks.npy")))
                    values = np.lib.format.read_array(io.BytesIO(zf.read(f"{key}.values.npy")))
                    changes[key] = (ticks, values)
        except (zipfile.BadZipFile, KeyError, ValueError, TypeError) as exc:
            raise DataError(f"{source}: not a resim outputs file ({exc})") from None
        return cls(meta, changes)
