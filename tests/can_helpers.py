"""cantools narrowed for the tests: a DBC file is a CAN database, a frame decodes to a dict."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cantools
from cantools.database.can import Database, Message


def load_dbc(path: Path | str, strict: bool = True) -> Database:
    """A DBC file as a CAN ``Database`` (cantools' loader is typed for every database kind)."""
    db = cantools.database.load_file(str(path), strict=strict)
    assert isinstance(db, Database), f"{path} is not a CAN database"
    return db


def decode_signals(message: Message, data: bytes | bytearray, **kwargs: Any) -> dict[str, Any]:
    """``message.decode`` of a plain (non-container) message: signal name → value."""
    decoded = message.decode(bytes(data), **kwargs)
    assert isinstance(decoded, dict), f"{message.name} decoded to {type(decoded).__name__}"
    return decoded
