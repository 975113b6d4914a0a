"""Load the configured DBC files into one cantools database (errors as one-line ConfigError)."""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from cantools.database.can import Database, Message

from controller.config.settings import Settings
from controller.errors import ConfigError

#: The logger cantools reports through (e.g. a message overwriting another one's frame id).
CANTOOLS_LOGGER = "cantools"


class _Collect(logging.Handler):
    """Keeps the messages of the records it is given."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(" ".join(record.getMessage().split()))


@contextmanager
def _cantools_notes(path: Path) -> Iterator[None]:
    """While loading ``path``: what cantools logs, as one ``powerctl: note: <file>: ...`` line
    per event on stderr instead of its own raw log lines."""
    logger = logging.getLogger(CANTOOLS_LOGGER)
    handler = _Collect()
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate
        for line in handler.lines:
            print(f"powerctl: note: {path}: {line}", file=sys.stderr)


def load_dbc_files(paths: list[Path], strict: bool = True, source: str = "config") -> Database:
    """Load and merge DBC files; a missing or invalid file names itself in the error, and what
    cantools reports while loading (a message overwriting another's frame id) is a note naming
    the file."""
    db = Database(strict=strict)
    for path in paths:
        if not path.is_file():
            raise ConfigError(f"{source}: DBC file not found: {path}")
        try:
            with _cantools_notes(path):
                db.add_dbc_file(str(path))
        except Exception as exc:  # cantools raises many types for bad files
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(f"{source}: cannot load DBC file {path}: {first}") from None
    return db


def load_settings_dbc(settings: Settings) -> Database:
    """The merged database of ``settings.dbc.files`` (paths relative to the config file)."""
    paths = [settings.resolve(f) for f in settings.dbc.files]
    return load_dbc_files(paths, settings.dbc.strict, settings.source)


def find_message(db: Database, name: str, source: str, key: str) -> Message:
    """Look a message up by name, or fail naming the config key and the known messages."""
    try:
        return db.get_message_by_name(name)
    except KeyError:
        known = ", ".join(sorted(m.name for m in db.messages)[:40])
        raise ConfigError(
            f"{source}: '{key}' names message '{name}', which is not in the DBC files"
            f" (known: {known})"
        ) from None
