"""Where jobs run: sequentially in this process, or on Dask distributed (a local cluster of worker
processes, or an existing cluster's scheduler).

An engine maps a function over items and hands each result (or the exception the function
raised) to a callback as soon as it is there, in completion order; the caller orders results
itself. Dask is imported only by :class:`DaskEngine`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

from controller.errors import InputError

T = TypeVar("T")
R = TypeVar("R")
#: Seconds to wait for a scheduler to answer and for its first worker.
CONNECT_TIMEOUT_S = 30.0


class Engine(Protocol):
    """What the run needs of an engine."""

    def describe(self) -> dict[str, Any]:
        """Engine name, worker count, scheduler (for the timing record only)."""
        ...

    def map(self, fn: Callable[[T], R], items: Sequence[T],
            on_done: Callable[[int, R | BaseException], None]) -> None:
        """Run ``fn`` on every item; ``on_done(index, result or exception)`` per item."""
        ...

    def close(self) -> None:
        """Release workers and connections."""
        ...


class LocalEngine:
    """Sequential, in this process."""

    def describe(self) -> dict[str, Any]:
        """See :meth:`Engine.describe`."""
        return {"engine": "local", "workers": 1, "scheduler": None}

    def map(self, fn: Callable[[T], R], items: Sequence[T],
            on_done: Callable[[int, R | BaseException], None]) -> None:
        """See :meth:`Engine.map`."""
        for i, item in enumerate(items):
            try:
                result: R | BaseException = fn(item)
            except Exception as exc:  # a failing job is reported, the others go on (as on Dask)
                result = exc
            on_done(i, result)

    def close(self) -> None:
        """Nothing to release."""


class DaskEngine:
    """Dask distributed: ``workers`` local worker processes, or the cluster at ``scheduler``."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None) -> None:
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise InputError(f"--engine dask needs Dask distributed ({exc}); install it with"
                             " pip install 'powerctl[resim]'") from None
        self._cluster: Any = None
        self._scheduler = scheduler
        if scheduler is not None:
            try:
                self.client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler"
                                 f" ({str(exc).splitlines()[0] if str(exc) else exc!r})"
                                 ) from None
        else:
            # The scheduler's HTTP server on a free loopback port: never 8787 taken by another
            # cluster (Dask warns then), never on every interface. The workers' statistical
            # profiler (a thread sampling the task's stack every 10 ms) is off: it takes CPU
            # from the jobs and nothing here reads it.
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                self._cluster = LocalCluster(n_workers=workers or 1, threads_per_worker=1,
                                             processes=True, dashboard_address="127.0.0.1:0")
            self.client = Client(self._cluster)
        try:
            self.client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except TimeoutError:
            self.close()
            raise InputError(f"--scheduler {scheduler}: no worker joined within"
                             f" {CONNECT_TIMEOUT_S:.0f} s") from None

    def describe(self) -> dict[str, Any]:
        """See :meth:`Engine.describe`."""
        workers = self.client.scheduler_info().get("workers", {})
        return {"engine": "dask", "workers": len(workers),
                "scheduler": self._scheduler or "local cluster"}

    def map(self, fn: Callable[[T], R], items: Sequence[T],
            on_done: Callable[[int, R | BaseException], None]) -> None:
        """See :meth:`Engine.map` (one task per item, results as they complete)."""
        from distributed import as_completed

        if not items:
            return
        futures = self.client.map(fn, list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures):
            try:
                result: R | BaseException = future.result()
            except Exception as exc:  # the task raised, or its worker died
                result = exc
            on_done(index[future.key], result)
            future.release()

    def close(self) -> None:
        """Close the client and, for a local cluster, its workers."""
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def open_engine(name: str, workers: int | None, scheduler: str | None) -> Engine:
    """The engine the command line asked for."""
    if name == "dask":
        return DaskEngine(workers, scheduler)
    return LocalEngine()
