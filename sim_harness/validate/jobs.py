"""Run one function over jobs, in spawned worker processes when more than one is asked for."""

from __future__ import annotations

import signal
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TypeVar

from controller.cli_contract import ignore_interrupt_in_worker
from sim_harness.progress import track

J = TypeVar("J")
R = TypeVar("R")


@contextmanager
def _interrupt_held() -> Iterator[None]:
    """Worker processes start with SIGINT ignored (they inherit the disposition, so a Ctrl-C
    during their start-up, before their initializer runs, never reaches them). In the parent the
    signal is blocked meanwhile: Linux keeps a blocked signal pending even while it is ignored, so
    a Ctrl-C in this window is delivered once the handler is back."""
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def map_jobs(fn: Callable[[J], R], jobs: Sequence[J], n_workers: int, desc: str) -> list[R]:
    """``[fn(j) for j in jobs]``, in up to ``n_workers`` spawned processes (in order), with a
    progress bar named ``desc``. Ctrl-C is the parent's: the workers ignore it and the pool is
    terminated on the way out (no worker tracebacks)."""
    if n_workers > 1 and len(jobs) > 1:
        import multiprocessing

        with _interrupt_held():
            pool = multiprocessing.get_context("spawn").Pool(
                min(n_workers, len(jobs)), initializer=ignore_interrupt_in_worker)
        with pool:
            return list(track(pool.imap(fn, jobs, chunksize=1), desc=desc, total=len(jobs),
                              unit=" file"))
    return [fn(j) for j in track(jobs, desc=desc, unit=" file")]
