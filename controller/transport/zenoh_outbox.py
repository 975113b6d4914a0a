"""Transmit side of one ``zenoh`` bus: a bounded queue emptied by one thread into Zenoh.

A Zenoh put with congestion control ``block`` waits while the link is saturated (a peer that stopped
reading); the thread takes that wait, so ``send(timeout)`` only ever waits for room in this queue
and can honour its timeout. Frames leave in the order they were queued.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable

import zenoh

log = logging.getLogger(__name__)


class Outbox:
    """At most ``size`` encoded frames waiting for (or inside) a Zenoh put."""

    def __init__(self, put: Callable[[bytes], None], size: int, name: str) -> None:
        self._put = put
        self.size = size
        self._queue: deque[bytes] = deque()
        self._lock = threading.Lock()
        self._not_empty = threading.Condition(self._lock)
        self._room = threading.Condition(self._lock)
        self.pending = 0  # queued + the one being put
        self.put_errors = 0
        self.full_events = 0
        self._closing = False
        self._thread = threading.Thread(target=self._run, name=f"{name}-tx", daemon=True)
        self._thread.start()

    def push(self, payload: bytes, timeout: float | None) -> bool:
        """Queue one frame; wait up to ``timeout`` s for room (``None``: as long as it takes).
        Returns False when the queue stayed full (or is closing)."""
        with self._lock:
            if self.pending >= self.size:
                self.full_events += 1
                if timeout is not None and timeout <= 0:
                    return False
                if not self._room.wait_for(
                    lambda: self.pending < self.size or self._closing, timeout
                ):
                    return False
            if self._closing:
                return False
            self._queue.append(payload)
            self.pending += 1
            self._not_empty.notify()
            return True

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until every queued frame has been handed to Zenoh (or ``timeout_s`` passes)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self.pending:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._room.wait(remaining)
            return True

    def close(self, timeout_s: float) -> int:
        """Hand what is queued to Zenoh for up to ``timeout_s``, stop the thread, and return how
        many frames it could not hand over (they are discarded)."""
        self.wait_idle(timeout_s)
        with self._lock:
            self._closing = True
            left = len(self._queue)
            self._queue.clear()
            self.pending -= left
            self._not_empty.notify_all()
            self._room.notify_all()
        if self._thread is not threading.current_thread():
            # A put still blocked in Zenoh returns once the session closes.
            self._thread.join(timeout=0.1)
        return left

    def _run(self) -> None:
        queue = self._queue
        while True:
            with self._lock:
                while not queue and not self._closing:
                    self._not_empty.wait()
                if not queue:
                    return
                payload = queue.popleft()
            try:
                self._put(payload)
            except zenoh.ZError:
                self.put_errors += 1
                log.debug("zenoh put failed", exc_info=True)
            with self._lock:
                self.pending -= 1
                self._room.notify_all()
