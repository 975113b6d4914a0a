"""The boot frame: a safe ``PowerLimits`` frame sent as soon as the bus is open.

Building the controller (numpy, cantools, the DBC, the models) takes the better part of a second
on a small computer, and a VCU that sees no ``PowerLimits`` frame meanwhile cannot tell a
starting controller from a missing one. Each start therefore keeps the controller's own first
``PowerLimits`` frame (no input has arrived yet: every limit 0, Status = FAULT, the reason of the
first missing input) with its rolling counter set to 0, one before the controller's first (1), in
a small cache file keyed by the sha256 of the config file, its DBC files and the powerctl
version. The next start sends it right after opening the bus, before the heavy imports; the
controller's frames follow with counter 1, 2, ... No valid cache entry (the first start, an
edited config or DBC, an unwritable cache folder): no boot frame, the first frame comes from the
controller as before.

A cache entry is used only when its key matches, its checksum is right and its limit fields are
all zero, so a stale or edited cache never publishes a limit.

Cache folder: ``$POWERCTL_CACHE_DIR``, else ``$XDG_CACHE_HOME/powerctl``, else
``~/.cache/powerctl``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from controller import __version__
from controller.can_crc import crc8_sae_j1850, with_crc8_in_byte7

if TYPE_CHECKING:
    from controller.config.settings import Settings

CACHE_DIR_ENV = "POWERCTL_CACHE_DIR"
#: The limit signals of PowerLimits that must be zero in a boot frame.
LIMIT_SIGNALS = ("DischargeCurrentLimit", "ChargeCurrentLimit", "DischargePowerLimit",
                 "ChargePowerLimit")
_log = logging.getLogger("powerctl.boot_frame")


def cache_dir() -> Path:
    """The folder of the boot-frame cache (see the module docstring)."""
    explicit = os.environ.get(CACHE_DIR_ENV)
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "powerctl"


def cache_key(settings: Settings) -> str:
    """sha256 (hex) of the powerctl version, the config file and its DBC files (in order)."""
    h = hashlib.sha256(__version__.encode())
    for path in (Path(settings.source), *(Path(settings.resolve(f)) for f in settings.dbc.files)):
        h.update(path.read_bytes())
    return h.hexdigest()


def _entry_path(key: str) -> Path:
    return cache_dir() / f"boot-{key[:32]}.json"


def _fields_zero(payload: int, fields: list[list[int]]) -> bool:
    return all((payload >> shift) & ((1 << length) - 1) == 0 for shift, length in fields)


def read_boot_frame(settings: Settings) -> can.Message | None:
    """The cached boot frame for these settings, or None (no entry, stale, or not safe)."""
    try:
        key = cache_key(settings)
        entry: Any = json.loads(_entry_path(key).read_text(encoding="utf-8"))
        data = bytes.fromhex(entry["data"])
        fields = [[int(s), int(n)] for s, n in entry["limit_fields"]]
        frame_id, extended = int(entry["arbitration_id"]), bool(entry["is_extended_id"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if (entry.get("key") != key or len(data) != 8 or crc8_sae_j1850(data[:7]) != data[7]
            or len(fields) != len(LIMIT_SIGNALS)
            or not _fields_zero(int.from_bytes(data, "little"), fields)):
        return None
    return can.Message(arbitration_id=frame_id, is_extended_id=extended, data=data,
                       is_rx=False)


def write_boot_frame(settings: Settings) -> Path | None:
    """Compute the controller's first PowerLimits frame (a throw-away controller, one step at
    t = 0), set its counter to 0 and cache it; None when it is not safe or cannot be written."""
    from controller.can_codec import field_layout
    from controller.cli_contract import write_text_atomic
    from controller.runtime.controller import Controller
    from controller.runtime.dbc import load_settings_dbc

    db = load_settings_dbc(settings)
    message = db.get_message_by_name("PowerLimits")
    probe = Controller(settings, db)
    first = next(f for f in probe.step(0.0) if f.arbitration_id == message.frame_id)
    counter = field_layout(message, message.get_signal_by_name("Counter"))
    fields = [[(f := field_layout(message, message.get_signal_by_name(n))).shift, f.length]
              for n in LIMIT_SIGNALS]
    payload = int.from_bytes(bytes(first.data), "little")
    payload &= ~(((1 << counter.length) - 1) << counter.shift)
    data = with_crc8_in_byte7(payload & ((1 << 56) - 1))
    if not _fields_zero(int.from_bytes(data, "little"), fields):
        return None  # a first frame with a limit above 0 is never replayed at the next start
    key = cache_key(settings)
    path = _entry_path(key)
    entry = {"key": key, "arbitration_id": first.arbitration_id,
             "is_extended_id": first.is_extended_id, "data": data.hex(), "limit_fields": fields}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, json.dumps(entry) + "\n")
    except OSError as exc:
        _log.info("boot frame not cached (%s): the next start publishes its first frame later",
                  exc)
        return None
    return path
