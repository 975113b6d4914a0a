"""Receive side of one ``zenoh`` bus: the bounded queue, the peers, and the loss accounting.

The Zenoh callbacks (network threads) hold this object, never the bus, so a bus that is dropped
without ``shutdown()`` can still be collected (python-can's ``BusABC.__del__`` then shuts it down).
"""

from __future__ import annotations

import contextlib
import threading
from collections import deque

import can
import zenoh
from can.typechecking import Channel

from controller.transport.wire import (
    ControlKind,
    WireFormatError,
    check_frame,
    decode_control,
    decode_frame,
    encode_control,
)

_SEQ_MASK = 0xFFFFFFFF


class Inbox:
    """Frames received by one bus (sender id ``own_id``), with per-sender sequence accounting.

    Counters: ``received_frames`` (queued), ``dropped_frames`` (oldest dropped, queue full),
    ``lost_frames`` (sequence gaps, plus the frames a departed sender announced but that never
    arrived), ``malformed_frames`` (samples that are not wire-format v1)."""

    def __init__(
        self, own_id: int, channel: Channel, size: int, receive_own: bool, reply_key: str
    ) -> None:
        self.own_id = own_id
        self.channel = channel
        self.size = size
        self.receive_own = receive_own
        self.reply_key = reply_key
        self.queue: deque[bytes] = deque()  # checked samples; decoded by the reader
        self.cond = threading.Condition()
        self._readers_waiting = 0
        self.closed = False
        self.received_frames = 0
        self.dropped_frames = 0
        self.malformed_frames = 0
        self.gap_frames = 0
        self._last_seq: dict[int, int] = {}
        self._final_seq: dict[int, int] = {}
        self.peers: set[int] = set()
        self.peers_lock = threading.Lock()

    @property
    def lost_frames(self) -> int:
        """Sequence gaps plus frames announced by departed senders that have not arrived."""
        with self.cond:
            tail = sum(
                (final - self._last_seq[sender]) & _SEQ_MASK
                for sender, final in self._final_seq.items()
                if sender in self._last_seq
            )
            return self.gap_frames + tail

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh network thread: check, count, suppress own frames, enqueue (drop oldest when
        full). Decoding into a ``can.Message`` is left to the reader: this thread stays short."""
        payload = sample.payload.to_bytes()
        try:
            sender, sequence = check_frame(payload)
        except WireFormatError:
            self.malformed_frames += 1
            return
        with self.cond:
            if sender == self.own_id:
                if not self.receive_own:
                    return
            else:
                last = self._last_seq.get(sender)
                if last is not None:
                    self.gap_frames += (sequence - last - 1) & _SEQ_MASK
                self._last_seq[sender] = sequence
            if len(self.queue) >= self.size:
                self.queue.popleft()
                self.dropped_frames += 1
            self.queue.append(payload)
            self.received_frames += 1
            if self._readers_waiting:
                self.cond.notify()

    def _message(self, payload: bytes) -> can.Message:
        frame = decode_frame(payload, self.channel)
        if frame.sender_id == self.own_id:
            frame.message.is_rx = False
        return frame.message

    def on_query(self, query: zenoh.Query) -> None:
        """Zenoh network thread: answer a hello/flush/bye with the last sequence seen from the
        asker (every frame it sent before the query is already queued here)."""
        payload = query.payload
        try:
            ask = decode_control(payload.to_bytes() if payload is not None else b"")
        except WireFormatError:
            self.malformed_frames += 1
            return
        with self.cond:
            last = self._last_seq.get(ask.bus_id)
            if ask.flag == ControlKind.BYE:
                self._final_seq[ask.bus_id] = ask.sequence
        reply = encode_control(int(last is not None), self.own_id, last or 0)
        with contextlib.suppress(zenoh.ZError):
            query.reply(self.reply_key, reply)

    def on_liveliness(self, sample: zenoh.Sample) -> None:
        """Track the other buses on this channel from their liveliness tokens."""
        try:
            bus_id = int(str(sample.key_expr).rsplit("/", 1)[1], 16)
        except ValueError:
            return
        if bus_id == self.own_id:
            return
        with self.peers_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.peers.add(bus_id)
            else:
                self.peers.discard(bus_id)

    def get(self, timeout: float | None) -> can.Message | None:
        """The oldest queued frame, waiting up to ``timeout`` s (``None``: forever); ``None`` if
        nothing came. Raises ``can.CanOperationError`` once closed (as python-can's buses do)."""
        if not self.closed:
            try:  # fast path, no lock: deque.popleft is atomic
                return self._message(self.queue.popleft())
            except IndexError:
                pass
        with self.cond:
            if not self.queue and not self.closed and (timeout is None or timeout > 0):
                self._readers_waiting += 1
                try:
                    if timeout is None:
                        while not self.queue and not self.closed:
                            self.cond.wait()
                    else:
                        self.cond.wait_for(lambda: bool(self.queue) or self.closed, timeout)
                finally:
                    self._readers_waiting -= 1
            if self.closed:
                raise can.CanOperationError("zenoh bus is shut down")
            payload = self.queue.popleft() if self.queue else None
        return None if payload is None else self._message(payload)

    def close(self) -> None:
        """Wake every blocked reader; later reads fail once the queue is empty."""
        with self.cond:
            self.closed = True
            self.cond.notify_all()
