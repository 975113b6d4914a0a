"""Run one function over jobs, in spawned worker processes when more than one is asked for."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeVar

J = TypeVar("J")
R = TypeVar("R")


def map_jobs(fn: Callable[[J], R], jobs: Sequence[J], n_workers: int) -> list[R]:
    """``[fn(j) for j in jobs]``, in up to ``n_workers`` spawned processes (in order)."""
    if n_workers > 1 and len(jobs) > 1:
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(min(n_workers, len(jobs))) as pool:
            return pool.map(fn, jobs, chunksize=1)
    return [fn(j) for j in jobs]
