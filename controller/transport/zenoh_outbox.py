"""Transmit side of one ``zenoh`` bus: a bounded queue emptied by one thread into Zenoh.

A Zenoh put with congestion control ``block`` waits while the link is saturated (a peer that stopped
reading); the thread takes that wait, so ``send(timeout)`` only ever waits for room in this queue
and can honour its timeout. A send that may wait as long as it takes (``timeout=None``) puts the
frame itself when nothing is queued (``put_now``): no thread hand-over. Frames of one sending
thread leave in the order they were sent.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

import zenoh

log = logging.getLogger(__name__)


class Outbox:
    """At most ``size`` encoded frames waiting for (or inside) a Zenoh put.

    The hand-over is a ``queue.SimpleQueue`` (C: the thread wakes without Python-level locking);
    ``pending`` is the difference of two counters each written by one side only."""

    def __init__(self, put: Callable[[bytes], None], size: int, name: str) -> None:
        self._put = put
        self.size = size
        self._queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._queued = 0  # written by senders only (under _count_lock: senders may be threads)
        self._count_lock = threading.Lock()
        self._done = 0  # written by the transmit thread only
        self._room = threading.Condition()
        self._room_waiters = 0
        self.put_errors = 0
        self.full_events = 0
        self._closing = False
        self._discard = False
        self._thread = threading.Thread(target=self._run, name=f"{name}-tx", daemon=True)
        self._thread.start()

    def put_now(self, payload: bytes) -> bool:
        """Put ``payload`` from the calling thread when no frame is queued or being put (it may
        wait while the link is saturated, as a Zenoh put does). False, and nothing done, when
        frames are queued: then ``push`` keeps the order."""
        if self._closing or self._queued != self._done:
            return False
        try:
            self._put(payload)
        except zenoh.ZError:
            self.put_errors += 1
            log.debug("zenoh put failed", exc_info=True)
        return True

    @property
    def pending(self) -> int:
        """Frames queued or being put."""
        return self._queued - self._done

    def push(self, payload: bytes, timeout: float | None) -> bool:
        """Queue one frame; wait up to ``timeout`` s for room (``None``: as long as it takes).
        Returns False when the queue stayed full (or is closing)."""
        if self._closing:
            return False
        if self._queued - self._done >= self.size:
            self.full_events += 1
            if timeout is not None and timeout <= 0:
                return False
            with self._room:
                self._room_waiters += 1
                try:
                    if not self._room.wait_for(
                        lambda: self._queued - self._done < self.size or self._closing, timeout
                    ):
                        return False
                finally:
                    self._room_waiters -= 1
            if self._closing:
                return False
        with self._count_lock:
            self._queued += 1
            self._queue.put(payload)
        return True

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until every queued frame has been handed to Zenoh (or ``timeout_s`` passes)."""
        deadline = time.monotonic() + timeout_s
        while self._queued > self._done:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.001)
        return True

    def close(self, timeout_s: float) -> int:
        """Hand what is queued to Zenoh for up to ``timeout_s``, stop the thread, and return how
        many frames it could not hand over (they are discarded)."""
        self.wait_idle(timeout_s)
        self._closing = True
        left = self._queued - self._done
        self._discard = True
        self._queue.put(None)
        with self._room:
            self._room.notify_all()
        if self._thread is not threading.current_thread():
            # A put still blocked in Zenoh returns once the session closes.
            self._thread.join(timeout=0.1)
        return left

    def _run(self) -> None:
        get = self._queue.get
        room = self._room
        low_water = self.size // 2
        while True:
            payload = get()
            if payload is None or self._discard:
                return
            try:
                self._put(payload)
            except zenoh.ZError:
                self.put_errors += 1
                log.debug("zenoh put failed", exc_info=True)
            self._done += 1
            # Wake a waiting sender only once the queue is half empty (or empty): it then queues
            # a batch while this thread puts one, instead of trading the GIL for every frame.
            if self._room_waiters and self._queued - self._done <= low_water:
                with room:
                    room.notify_all()
