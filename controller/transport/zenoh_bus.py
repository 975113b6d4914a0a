"""A python-can interface carrying CAN frames over Zenoh: ``can.Bus(interface="zenoh")``.

Registered through the ``can.interface`` entry point ``zenoh``. Frames of channel ``X`` travel on
the key expression ``<key_prefix>/X`` (default ``powerctl/can/X``), one frame per sample, in the
wire format of :mod:`controller.transport.wire`. With default options every process on the machine
that opens the same channel sees the others' frames (loopback hub, see :mod:`.zenoh_session` and
``docs/zenoh.md``). A bus never receives its own frames unless ``receive_own_messages=True``.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import random
import time
import weakref
from collections.abc import Sequence
from typing import Any

import can
import zenoh
from can import CanOperationError, CanProtocol
from can.typechecking import AutoDetectedConfig, CanFilters, Channel

from controller.transport.wire import (
    ControlKind,
    WireFormatError,
    decode_control,
    encode_control,
    encode_frame,
)
from controller.transport.zenoh_inbox import Inbox
from controller.transport.zenoh_options import ZenohBusOptions
from controller.transport.zenoh_outbox import Outbox
from controller.transport.zenoh_session import ZenohConfigError, ZenohLink, detect_channels

log = logging.getLogger(__name__)

DEFAULT_CHANNEL = "vehicle"
#: Liveliness tokens ``<key>/bus/<sender id hex>`` announce each open bus on a channel.
_BUS_TOKEN = "bus"
#: Queryables ``<key>/flush/<sender id hex>``: a bus answers once it has queued every earlier frame.
_FLUSH = "flush"
#: How long ``shutdown`` waits for receivers to acknowledge its departure notice (s).
_BYE_TIMEOUT_S = 2.0
_CONGESTION = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}
#: Every bus open in this process (``_detect_available_configs``).
_OPEN_BUSES: weakref.WeakSet[ZenohBus] = weakref.WeakSet()


class ZenohSendTimeout(CanOperationError, TimeoutError):
    """``send(msg, timeout)``: the transmit queue stayed full for ``timeout`` s (a peer is not
    reading, or the link is saturated). Also a ``TimeoutError``, so callers can tell a stall from
    other send failures without knowing the interface."""


def channel_key(key_prefix: str, channel: str) -> str:
    """The key expression of one CAN channel; rejects wildcards and empty chunks."""
    key = f"{key_prefix.strip('/')}/{channel}"
    if not channel or any(tok in key for tok in ("*", "$", "?", "#", "//")) or key.endswith("/"):
        raise ZenohConfigError(
            f"zenoh bus channel {channel!r} / key_prefix {key_prefix!r}: expected plain names "
            "without wildcards (*, $, ?, #) or empty parts"
        )
    try:
        return str(zenoh.KeyExpr(key))
    except zenoh.ZError:
        raise ZenohConfigError(f"zenoh bus: {key!r} is not a valid key expression") from None


class ZenohBus(can.BusABC):
    """CAN over Zenoh (options: :class:`~controller.transport.zenoh_options.ZenohBusOptions`,
    given as keyword arguments or as ``options=``; ``docs/zenoh.md`` lists them).

    ``can.Bus(...)`` returns once every bus already open on the channel has answered a query sent
    after this bus declared itself: a frame sent next reaches each of them, and theirs reach this
    one. ``send(msg, timeout)`` queues the frame for the transmit thread; it waits for room at most
    ``timeout`` s and raises ``can.CanOperationError`` after that. ``send(msg)`` (no timeout: it
    may wait as long as it takes) puts the frame itself when nothing is queued.
    ``shutdown()`` hands every queued frame to Zenoh and waits until the other buses confirm they
    hold it (``shutdown_flush_s``); what it cannot confirm it logs as a warning and counts in
    ``unconfirmed_frames``, and the receivers count what never arrived in ``lost_frames``.

    Received frames carry the sender's send time (seconds since the epoch) as ``timestamp`` and
    this bus's ``channel`` as given. Counters: ``received_frames``, ``dropped_frames`` (receive
    queue full), ``lost_frames``, ``malformed_frames``, ``send_timeouts``, ``unconfirmed_frames``.
    """

    def __init__(
        self,
        channel: Channel | None = DEFAULT_CHANNEL,
        can_filters: CanFilters | None = None,
        options: ZenohBusOptions | None = None,
        **kwargs: Any,
    ) -> None:
        parsed, rest = ZenohBusOptions.split_kwargs(kwargs)
        if options is not None and parsed != ZenohBusOptions():
            raise ZenohConfigError("zenoh bus: give the options either as options= or as keywords")
        opts = options if options is not None else parsed
        self.options = opts
        self.channel = DEFAULT_CHANNEL if channel is None else channel
        self.channel_name = str(self.channel)
        self.key_expr = channel_key(opts.key_prefix, self.channel_name)
        self.receive_own_messages = opts.receive_own_messages
        self.preserve_timestamps = opts.preserve_timestamps
        self.rx_queue_size = opts.rx_queue_size
        self.shutdown_flush_s = opts.shutdown_flush_s
        self._can_protocol = CanProtocol.CAN_FD if opts.fd else CanProtocol.CAN_20
        self.sender_id = random.getrandbits(64)
        self._sequence = itertools.count()
        self._last_sent_seq = -1
        self._confirmed_seq = -1
        self._closed = False
        self.send_timeouts = 0
        self.unconfirmed_frames = 0
        self._flush_key = f"{self.key_expr}/{_FLUSH}/{self.sender_id:016x}"
        self._inbox = Inbox(
            self.sender_id, self.channel, opts.rx_queue_size, opts.receive_own_messages,
            self._flush_key,
        )
        self._link = ZenohLink(opts.link, name=f"zenoh-can-{self.channel_name}")
        try:
            self._declare(opts)
            self._confirm_routes(opts.link.open_timeout_s)
        except zenoh.ZError as exc:
            self._link.close()
            raise can.CanInitializationError(f"zenoh bus {self.key_expr}: {exc}") from None
        except can.CanInitializationError:
            self._link.close()
            raise
        publisher = self._publisher
        self._outbox = Outbox(publisher.put, opts.tx_queue_size, f"zenoh-can-{self.channel_name}")
        self.channel_info = f"Zenoh CAN {self.key_expr} via {self._link.describe()}"
        super().__init__(channel=self.channel, can_filters=can_filters, **rest)
        _OPEN_BUSES.add(self)

    def _declare(self, opts: ZenohBusOptions) -> None:
        """Subscriber, publisher, flush queryable, then the liveliness token (in that order: a
        peer that sees the token or answers a later query has seen the subscriber)."""
        session = self._link.session
        inbox = self._inbox
        self._subscriber = session.declare_subscriber(
            self.key_expr, zenoh.handlers.Callback(inbox.on_sample, indirect=True)
        )
        self._publisher = session.declare_publisher(
            self.key_expr,
            congestion_control=_CONGESTION[opts.congestion_control],
            express=opts.express,
            reliability=zenoh.Reliability.RELIABLE,
            allowed_destination=(
                zenoh.Locality.ANY if opts.receive_own_messages else zenoh.Locality.REMOTE
            ),
        )
        self._flush_answerer = session.declare_queryable(
            self._flush_key, zenoh.handlers.Callback(inbox.on_query, indirect=False)
        )
        liveliness = session.liveliness()
        self._peer_watch = liveliness.declare_subscriber(
            f"{self.key_expr}/{_BUS_TOKEN}/*",
            zenoh.handlers.Callback(inbox.on_liveliness, indirect=False),
            history=True,
        )
        self._token = liveliness.declare_token(
            f"{self.key_expr}/{_BUS_TOKEN}/{self.sender_id:016x}"
        )

    def _ask(
        self, kind: ControlKind, timeout_s: float, priority: zenoh.Priority | None = None
    ) -> dict[int, int | None]:
        """Query every other bus's flush queryable; {bus id: last sequence it holds from us}.

        The query travels behind every frame sent before it (same link, same priority), so a
        bus's answer means it holds them all; Zenoh ends the query once all known buses answered.
        """
        answers: dict[int, int | None] = {}
        replies = self._link.session.get(
            f"{self.key_expr}/{_FLUSH}/*",
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=max(timeout_s, 0.001),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
            allowed_destination=zenoh.Locality.ANY,
            payload=encode_control(int(kind), self.sender_id, max(self._last_sent_seq, 0)),
            priority=priority,
        )
        for reply in replies:
            ok = reply.ok
            if ok is None or str(ok.key_expr) == self._flush_key:
                continue
            try:
                ans = decode_control(ok.payload.to_bytes())
            except WireFormatError:
                continue
            answers[ans.bus_id] = ans.sequence if ans.flag else None
        return answers

    def _confirm_routes(self, timeout_s: float) -> None:
        """Return once every bus already open on the channel answered (see the class doc)."""
        deadline = time.monotonic() + max(timeout_s, 0.1)
        while True:
            answered = self._ask(ControlKind.HELLO, deadline - time.monotonic())
            with self._inbox.peers_lock:
                known = set(self._inbox.peers)
            # ...and our publisher sees their subscribers (Zenoh's own matching status).
            if known <= set(answered) and (not known or self._publisher_matches()):
                return
            if time.monotonic() >= deadline:
                raise can.CanInitializationError(
                    f"zenoh bus {self.key_expr}: {len(known - set(answered))} of the buses open "
                    f"on the channel did not answer within {timeout_s:g} s"
                )
            time.sleep(0.005)

    def _publisher_matches(self) -> bool:
        """Zenoh's matching status of our publisher (an object with ``matching`` in 1.x; the
        type stubs say bool)."""
        status: Any = self._publisher.matching_status
        return bool(getattr(status, "matching", status))

    @property
    def is_hub(self) -> bool:
        """True while this bus hosts the loopback hub (auto mode)."""
        return self._link.is_hub

    @property
    def hub_takeovers(self) -> int:
        """How many times this bus took the hub over after its holder went away."""
        return self._link.takeovers

    @property
    def session(self) -> zenoh.Session:
        """The Zenoh session carrying this bus's frames (read-only use, e.g. ``info``)."""
        return self._link.session

    @property
    def received_frames(self) -> int:
        """Frames put into the receive queue."""
        return self._inbox.received_frames

    @property
    def dropped_frames(self) -> int:
        """Frames dropped because the receive queue was full (the oldest goes)."""
        return self._inbox.dropped_frames

    @property
    def lost_frames(self) -> int:
        """Frames other buses sent that never arrived (sequence gaps, unconfirmed tails)."""
        return self._inbox.lost_frames

    @property
    def malformed_frames(self) -> int:
        """Samples on the channel's keys that are not wire-format v1."""
        return self._inbox.malformed_frames

    @property
    def tx_pending(self) -> int:
        """Frames queued for transmission and not yet handed to Zenoh."""
        return self._outbox.pending

    def peer_count(self) -> int:
        """How many other ``ZenohBus`` instances are open on this channel (liveliness tokens)."""
        with self._inbox.peers_lock:
            return len(self._inbox.peers)

    def has_subscribers(self) -> bool:
        """Whether another ``ZenohBus`` currently listens on this channel."""
        return self.peer_count() > 0

    def wait_for_peers(self, timeout_s: float, count: int = 1) -> bool:
        """Wait up to ``timeout_s`` until at least ``count`` other buses are on this channel.

        Frames sent while nobody listens reach nobody, as on a CAN bus with no other node; a bus
        opened later receives what is sent after its ``can.Bus(...)`` returned."""
        deadline = time.monotonic() + timeout_s
        while self.peer_count() < count:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until every other bus on the channel holds all frames sent so far; give up after
        ``timeout_s`` without progress (a bus that takes in no more of our frames).

        Returns whether every bus known through liveliness confirmed the last frame sent."""
        if not self._outbox.wait_idle(timeout_s):
            return False
        last = self._last_sent_seq
        if last <= self._confirmed_seq:
            return True
        target = last & 0xFFFFFFFF
        previous: dict[int, int | None] = {}
        while True:
            try:
                # Ahead of the frames still queued in Zenoh: the answers show how far each got.
                answers = self._ask(ControlKind.FLUSH, timeout_s, priority=zenoh.Priority.REAL_TIME)
            except zenoh.ZError:
                return False
            with self._inbox.peers_lock:
                known = set(self._inbox.peers)
            if all(answers.get(peer) == target for peer in known):
                self._confirmed_seq = last
                return True
            progressed = any(
                answers.get(peer) is not None and answers.get(peer) != previous.get(peer)
                for peer in known
            )
            if not progressed:
                return False
            previous = answers
            time.sleep(0.02)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._inbox.get(timeout), False
        except CanOperationError:
            raise CanOperationError(f"zenoh bus {self.key_expr} is shut down") from None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` for transmission, waiting at most ``timeout`` s for room in the transmit
        queue (0: never wait). With ``timeout=None`` (as long as it takes) and nothing queued the
        frame is put from this thread. Raises ``can.CanOperationError`` when the timeout passes,
        the frame cannot be encoded, or the bus is shut down."""
        if self._closed:
            raise CanOperationError(f"zenoh bus {self.key_expr} is shut down")
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise CanOperationError(
                f"zenoh bus {self.key_expr}: CAN FD frame on a classic bus (open it with fd=True)"
            )
        timestamp_s = msg.timestamp if self.preserve_timestamps else time.time()
        outbox = self._outbox
        if outbox.pending >= outbox.size and timeout is not None and timeout <= 0:
            self.send_timeouts += 1
            raise ZenohSendTimeout(
                f"zenoh bus {self.key_expr}: send timed out, {outbox.pending} frames still queued"
            )
        seq = next(self._sequence)
        try:
            payload = encode_frame(msg, timestamp_s, self.sender_id, seq)
        except WireFormatError as exc:
            self._sequence = itertools.count(seq)  # the number was not used
            raise CanOperationError(f"zenoh bus {self.key_expr}: {exc}") from None
        if timeout is None and outbox.put_now(payload):
            self._last_sent_seq = seq
            return
        if not outbox.push(payload, timeout):
            self._sequence = itertools.count(seq)
            if self._closed:
                raise CanOperationError(f"zenoh bus {self.key_expr} is shut down")
            self.send_timeouts += 1
            raise ZenohSendTimeout(
                f"zenoh bus {self.key_expr}: send timed out after {timeout:g} s, "
                f"{outbox.pending} frames still queued"
            )
        self._last_sent_seq = seq

    def shutdown(self) -> None:
        """Deliver what was sent (``shutdown_flush_s``), undeclare, close the session and release
        the hub port; wakes blocked receivers. Undelivered frames are logged and counted."""
        super().shutdown()
        if self._closed:
            return
        self._closed = True
        _OPEN_BUSES.discard(self)
        budget_s = self.shutdown_flush_s
        not_sent = self._outbox.close(budget_s)
        last = self._last_sent_seq
        unconfirmed = 0
        if last > self._confirmed_seq:
            delivered = not_sent == 0 and budget_s > 0 and self.flush(budget_s)
            if not delivered:
                unconfirmed = last - self._confirmed_seq
                self._announce_departure()
        if unconfirmed:
            self.unconfirmed_frames += unconfirmed
            log.warning(
                "zenoh bus %s: shut down with %d frame(s) not confirmed delivered to every bus "
                "(%d never handed to Zenoh); receivers count what they missed in lost_frames",
                self.key_expr, unconfirmed, not_sent,
            )
        self._inbox.close()
        for entity in (
            self._token,
            self._peer_watch,
            self._flush_answerer,
            self._subscriber,
            self._publisher,
        ):
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        self._link.close()

    def _announce_departure(self) -> None:
        """Tell the receivers our last sequence number ahead of any frame still in flight, so
        they count the ones that will never arrive."""
        with contextlib.suppress(zenoh.ZError):
            self._ask(ControlKind.BYE, _BYE_TIMEOUT_S, priority=zenoh.Priority.REAL_TIME)

    @staticmethod
    def _detect_available_configs() -> Sequence[AutoDetectedConfig]:
        """The channels with a bus open: in this process, and on the default loopback hub."""
        channels = {bus.channel_name: bus.channel for bus in list(_OPEN_BUSES)}
        for name in detect_channels(ZenohBusOptions().key_prefix):
            channels.setdefault(name, name)
        return [{"interface": "zenoh", "channel": ch} for ch in channels.values()]


__all__ = ["ZenohBus", "ZenohBusOptions", "ZenohConfigError", "ZenohSendTimeout", "channel_key"]
