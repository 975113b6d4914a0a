"""Run one function over jobs, in spawned worker processes when more than one is asked for."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeVar

from controller.cli_contract import ignore_interrupt_in_worker
from sim_harness.progress import track

J = TypeVar("J")
R = TypeVar("R")


def map_jobs(fn: Callable[[J], R], jobs: Sequence[J], n_workers: int, desc: str) -> list[R]:
    """``[fn(j) for j in jobs]``, in up to ``n_workers`` spawned processes (in order), with a
    progress bar named ``desc``. Ctrl-C is the parent's: the workers ignore it and the pool is
    terminated on the way out (no worker tracebacks)."""
    if n_workers > 1 and len(jobs) > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(
                min(n_workers, len(jobs)), initializer=ignore_interrupt_in_worker) as pool:
            return list(track(pool.imap(fn, jobs, chunksize=1), desc=desc, total=len(jobs),
                              unit=" file"))
    return [fn(j) for j in track(jobs, desc=desc, unit=" file")]
