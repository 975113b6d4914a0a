"""Put a finished section in place, atomically: ``DIR/<name>.md`` and ``DIR/<name>/``.

Figures are staged in ``DIR/.<name>.partial/`` and swapped in only once the section has run; an
error or Ctrl-C before that removes the staging folder and leaves the previous report untouched.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from controller.cli_contract import write_text_atomic


def staging_dir(out: Path, name: str) -> Path:
    """The staging folder of a section's figures (same file system as the report)."""
    return out / f".{name}.partial"


@contextlib.contextmanager
def staged(out: Path, name: str) -> Iterator[Path]:
    """A fresh, empty staging folder, removed on the way out whatever happens."""
    stage = staging_dir(out, name)
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    try:
        yield stage
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def publish(out: Path, name: str, markdown: str, stage: Path) -> None:
    """Swap the staged figures in as ``DIR/<name>/`` (none: the folder goes) and write the
    Markdown file."""
    final = out / name
    old = out / f".{name}.old"
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        os.replace(final, old)
    if any(stage.iterdir()):
        os.replace(stage, final)
    write_text_atomic(out / f"{name}.md", markdown)
    shutil.rmtree(old, ignore_errors=True)
