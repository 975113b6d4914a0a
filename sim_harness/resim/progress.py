"""Progress of a re-simulation on a terminal: one line per finished log and an overall bar."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO


@contextmanager
def progress(total: int, what: str, stream: TextIO | None = None
             ) -> Iterator[Callable[[str], None]]:
    """Yield ``done(line)``: call it once per finished item with a line about it ("" for none).
    On a terminal (``stream``, default stderr) the line is printed above a bar of ``total``
    items; when the stream is not a terminal (piped, redirected, CI) nothing is printed."""
    out = sys.stderr if stream is None else stream
    if not out.isatty():
        yield lambda line: None
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=what, unit="log", file=out, dynamic_ncols=True) as bar:
        def done(line: str) -> None:
            if line:
                bar.write(line, file=out)
            bar.update(1)

        yield done
