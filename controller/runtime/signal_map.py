"""Signal mapping: configured inputs → decoded, scaled, checked SI values in a :class:`Snapshot`.

Only mapped frames are decoded, and only their mapped signals (compiled decoders). A frame with an
unknown ID, a wrong DLC, a value outside the DBC range, a NaN after scaling or an implausible SI
value is counted and dropped whole: the message's receive time is not refreshed, so persistent
garbage makes the message stale and the limits fall to their safe values — never rise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

from cantools.database.can import Database, Message

from controller.can_codec import FieldLayout, NotCompilable, compile_decoder, field_layout
from controller.can_crc import orion_checksum
from controller.config.settings import Settings
from controller.errors import ConfigError
from controller.limits.reasons import Reason
from controller.runtime.dbc import find_message
from controller.runtime.snapshot import Snapshot

EXTENDED_FLAG = 1 << 31


def frame_key(arbitration_id: int, is_extended: bool) -> int:
    """Dictionary key of a frame: its ID with bit 31 set for extended (29-bit) IDs."""
    return arbitration_id | EXTENDED_FLAG if is_extended else arbitration_id


@dataclass
class FrameCounters:
    """What happened to received frames (monotonic counts)."""

    decoded: int = 0
    unknown_id: int = 0
    wrong_dlc: int = 0
    decode_error: int = 0
    out_of_dbc_range: int = 0
    not_finite: int = 0
    implausible: int = 0
    bad_checksum: int = 0
    repeated_counter: int = 0
    counter_jumps: int = 0

    def rejected(self) -> int:
        """Frames of mapped messages that were dropped."""
        return (
            self.wrong_dlc
            + self.decode_error
            + self.out_of_dbc_range
            + self.not_finite
            + self.implausible
            + self.bad_checksum
            + self.repeated_counter
        )


@dataclass
class _Target:
    input_index: int
    scale: float
    offset: float
    sign: float
    dbc_min: float
    dbc_max: float
    si_min: float
    si_max: float
    #: two's-complement reinterpretation of the raw value (0 = off) with the DBC scale/offset
    signed_bits: int = 0
    dbc_scale: float = 1.0
    dbc_offset: float = 0.0
    #: position of the quadrature component in the decoded values (-1: none)
    quad_index: int = -1


@dataclass
class MappedMessage:
    """One mapped frame: how to decode it and where its values go."""

    name: str
    message_index: int
    frame_id: int
    is_extended: bool
    length: int
    timeout_s: float
    stale_reason: Reason
    decode: Callable[[bytes | bytearray], tuple[float, ...]]
    targets: list[_Target] = field(default_factory=list)
    orion_checksum: bool = False
    #: modulus of the rolling counter (0: no counter); its value is decoded after the targets
    counter_modulus: int = 0
    counter_index: int = -1
    last_counter: int = -1
    #: fused decode-check-store function (None: the generic path); see _compile_ingest
    fast: Callable[[bytes | bytearray, float], bool] | None = None
    #: bit fields of the decoded signals for the generic path (None: ``decode``, i.e. cantools)
    fields: list[_Field] | None = None
    has_little_endian: bool = False
    has_big_endian: bool = False


@dataclass
class _Field:
    """One decoded signal's bits in the frame read as one integer, and its DBC scaling."""

    big_endian: bool
    shift: int
    mask: int
    #: the sign bit of a signed field (0: unsigned) and the value subtracted when it is set
    sign_bit: int
    span: int
    scale: float
    offset: float

    @classmethod
    def of(cls, layout: FieldLayout) -> _Field:
        signed = layout.signed
        return cls(layout.big_endian, layout.shift, (1 << layout.length) - 1,
                   1 << (layout.length - 1) if signed else 0, 1 << layout.length if signed else 0,
                   layout.scale, layout.offset)


@dataclass
class PlannedMessage:
    """One mapped message of the plan, with what the fused decoder is generated from."""

    mapped: MappedMessage
    dbc_message: Message
    #: the signals its decoder returns, in order: the inputs', the counter, the quadratures
    decoded: list[str]


@dataclass
class SignalPlan:
    """How every mapped frame is decoded, checked and stored: from the config and DBC alone."""

    input_names: tuple[str, ...]
    messages: list[PlannedMessage]


def build_signal_plan(settings: Settings, db: Database) -> SignalPlan:
    """The decoding plan of the configured inputs (raises ConfigError naming what is wrong)."""
    input_names = tuple(settings.inputs)
    snapshot_index = {n: i for i, n in enumerate(input_names)}
    by_message: dict[str, list[str]] = {}
    for name, mapping in settings.inputs.items():
        by_message.setdefault(mapping.message, []).append(name)
    planned: list[PlannedMessage] = []
    by_key: dict[int, MappedMessage] = {}
    for msg_name, names in by_message.items():
        p = _plan_message(settings, db, msg_name, names, len(planned), snapshot_index)
        key = frame_key(p.mapped.frame_id, p.mapped.is_extended)
        if key in by_key:
            raise ConfigError(
                f"{settings.source}: messages '{by_key[key].name}' and '{msg_name}' map"
                f" the same frame ID 0x{p.mapped.frame_id:X}; map both inputs from one message"
                " table"
            )
        by_key[key] = p.mapped
        planned.append(p)
    return SignalPlan(input_names, planned)


def _plan_message(settings: Settings, db: Database, msg_name: str, input_names: list[str],
                  message_index: int, snapshot_index: dict[str, int]) -> PlannedMessage:
    """The plan of one configured message table and the inputs it carries."""
    msg_cfg = settings.messages[msg_name]
    dbc_name = msg_cfg.dbc_message or msg_name
    message = find_message(db, dbc_name, settings.source, f"messages.{msg_name}")
    node_ids = {inv.name: inv.node_id for inv in settings.inverters}
    frame_id = message.frame_id | (node_ids[msg_cfg.inverter] if msg_cfg.inverter else 0)
    signals = [settings.inputs[n].signal for n in input_names]
    decoded = list(signals)
    counter_index, counter_modulus = _add_counter(settings, msg_name, message, dbc_name, decoded)
    quad_pos: dict[str, int] = {}
    for n in input_names:
        q = settings.inputs[n].quadrature_signal
        if q:
            quad_pos[n] = len(decoded)
            decoded.append(q)
    _check_signals_exist(settings, message, dbc_name,
                         input_names + list(quad_pos),
                         signals + [settings.inputs[n].quadrature_signal for n in quad_pos])
    # the bit layouts, checked against cantools (compile_decoder verifies them): a message
    # whose layout would disagree is decoded by cantools, by every path
    try:
        decode = compile_decoder(message, decoded)
        layouts = [field_layout(message, message.get_signal_by_name(n)) for n in decoded]
    except NotCompilable:
        decode, layouts = _cantools_decoder(message, decoded), []
    mapped = MappedMessage(
        name=msg_name,
        message_index=message_index,
        frame_id=frame_id,
        is_extended=bool(message.is_extended_frame),
        length=message.length,
        timeout_s=msg_cfg.timeout_s,
        stale_reason=Reason[msg_cfg.stale_reason],
        decode=decode,
        orion_checksum=msg_cfg.checksum == "orion",
        counter_modulus=counter_modulus,
        counter_index=counter_index,
    )
    for n, sig_name in zip(input_names, signals, strict=True):
        mapped.targets.append(_target(settings, message, n, sig_name, snapshot_index[n],
                                      quad_pos.get(n, -1)))
    if layouts:
        mapped.fields = [_Field.of(f) for f in layouts]
        mapped.has_little_endian = any(not f.big_endian for f in layouts)
        mapped.has_big_endian = any(f.big_endian for f in layouts)
    return PlannedMessage(mapped, message, decoded)


def _add_counter(settings: Settings, msg_name: str, message: Message, dbc_name: str,
                 decoded: list[str]) -> tuple[int, int]:
    """Append the message's rolling counter to ``decoded``: (its position, its modulus), or
    (-1, 0) without a counter."""
    counter_name = settings.messages[msg_name].counter_signal
    if not counter_name:
        return -1, 0
    try:
        counter = message.get_signal_by_name(counter_name)
    except KeyError:
        raise ConfigError(
            f"{settings.source}: 'messages.{msg_name}.counter_signal' ="
            f" '{counter_name}' is not a signal of {dbc_name}"
        ) from None
    decoded.append(counter.name)
    return len(decoded) - 1, 1 << counter.length


def _check_signals_exist(settings: Settings, message: Message, dbc_name: str,
                         input_names: list[str], wanted: list[str]) -> None:
    """Every configured signal name is one of the DBC message's."""
    for n, signal in zip(input_names, wanted, strict=True):
        if signal not in {s.name for s in message.signals}:
            known = ", ".join(s.name for s in message.signals)
            raise ConfigError(
                f"{settings.source}: 'inputs.{n}.signal' = '{signal}' is not a signal of"
                f" {dbc_name} (signals: {known})"
            )


def _target(settings: Settings, message: Message, input_name: str, signal_name: str,
            input_index: int, quad_index: int) -> _Target:
    """Where one decoded signal goes and how it is scaled and checked."""
    mapping = settings.inputs[input_name]
    sig = message.get_signal_by_name(signal_name)
    return _Target(
        input_index=input_index,
        scale=mapping.scale,
        offset=mapping.offset,
        sign=mapping.sign,
        # A small tolerance: the DBC range is physical, decoding is float.
        dbc_min=-math.inf if sig.minimum is None else float(sig.minimum) - 1e-9,
        dbc_max=math.inf if sig.maximum is None else float(sig.maximum) + 1e-9,
        si_min=mapping.min,
        si_max=mapping.max,
        signed_bits=mapping.signed_bits,
        dbc_scale=float(sig.scale),
        dbc_offset=float(sig.offset),
        quad_index=quad_index,
    )


#: True when this module runs compiled (mypyc): its generic path, native code, then beats the
#: generated per-message functions, which ``exec`` builds and which always run interpreted.
RUNS_COMPILED = not __file__.endswith(".py")


class SignalMap:
    """Decode mapped frames into a :class:`Snapshot` and track each message's age."""

    def __init__(self, settings: Settings, db: Database, compiled: bool | None = None) -> None:
        """``compiled``: generate a fused function per message (default: only when this module
        runs interpreted, see :data:`RUNS_COMPILED`)."""
        if compiled is None:
            compiled = not RUNS_COMPILED
        plan = build_signal_plan(settings, db)
        self.snapshot = Snapshot(plan.input_names)
        self.counters = FrameCounters()
        self.messages: list[MappedMessage] = [p.mapped for p in plan.messages]
        self.message_stamps_s: list[float] = [-math.inf] * len(self.messages)
        #: Time of the last rejected frame of each message (-inf: none yet).
        self.message_rejected_s: list[float] = [-math.inf] * len(self.messages)
        self._by_key: dict[int, MappedMessage] = {
            frame_key(m.frame_id, m.is_extended): m for m in self.messages
        }
        if compiled:
            self._attach_fused(plan)
        self._scratch = [0.0] * max((len(m.targets) for m in self.messages), default=0)
        self._raw = [0.0] * max((len(m.fields or ()) for m in self.messages), default=0)

    def _attach_fused(self, plan: SignalPlan) -> None:
        """A generated ingest function for every message with bit fields (see
        :meth:`_compile_ingest`); the others keep the generic path."""
        for p in plan.messages:
            if p.mapped.fields is not None:
                try:
                    p.mapped.fast = self._compile_ingest(p.dbc_message, p.mapped, p.decoded)
                except NotCompilable:
                    p.mapped.fast = None

    def message_for(self, arbitration_id: int, is_extended: bool) -> MappedMessage | None:
        """The mapped message of a frame, or None."""
        return self._by_key.get(frame_key(arbitration_id, is_extended))

    def ingest(
        self, arbitration_id: int, is_extended: bool, data: bytes | bytearray, now_s: float
    ) -> bool:
        """Decode one received frame into the snapshot; return whether it was accepted."""
        mapped = self._by_key.get(arbitration_id | EXTENDED_FLAG if is_extended else arbitration_id)
        if mapped is None:
            self.counters.unknown_id += 1
            return False
        fast = mapped.fast
        if fast is not None:
            return fast(data, now_s)
        reason = _ok
        if len(data) != mapped.length:
            reason = "wrong_dlc"
        elif mapped.orion_checksum and orion_checksum(arbitration_id, data) != data[-1]:
            reason = "bad_checksum"
        else:
            raw_values: list[float]
            fields = mapped.fields
            if fields is not None:
                raw_values = self._raw
                le = int.from_bytes(data, "little") if mapped.has_little_endian else 0
                be = int.from_bytes(data, "big") if mapped.has_big_endian else 0
                for j, f in enumerate(fields):
                    r = ((be if f.big_endian else le) >> f.shift) & f.mask
                    if r & f.sign_bit:
                        r -= f.span
                    raw_values[j] = r * f.scale + f.offset
            else:
                try:
                    raw_values = list(mapped.decode(data))
                except Exception:  # a corrupt frame must never stop the loop
                    reason = "decode_error"
            if reason is _ok:
                scratch = self._scratch
                for i, t in enumerate(mapped.targets):
                    v = raw_values[i]
                    if t.signed_bits:
                        v = _as_signed(v, t)
                    elif not (t.dbc_min <= v <= t.dbc_max):
                        reason = "out_of_dbc_range"
                        break
                    if t.quad_index >= 0:
                        v = math.hypot(v, raw_values[t.quad_index])
                    si = t.sign * (v * t.scale + t.offset)
                    if si - si != 0.0:  # NaN or ±inf
                        reason = "not_finite"
                        break
                    if not (t.si_min <= si <= t.si_max):
                        reason = "implausible"
                        break
                    scratch[i] = si
                if reason is _ok and mapped.counter_modulus:
                    counter = int(raw_values[mapped.counter_index])
                    last = mapped.last_counter
                    if counter == last:
                        reason = "repeated_counter"  # a stuck sender repeats its last frame
                    else:
                        if last >= 0 and counter != (last + 1) % mapped.counter_modulus:
                            self.counters.counter_jumps += 1
                        mapped.last_counter = counter
        if reason is not _ok:
            setattr(self.counters, reason, getattr(self.counters, reason) + 1)
            self.message_rejected_s[mapped.message_index] = now_s
            return False
        values = self.snapshot.values
        stamps = self.snapshot.stamps_s
        for i, t in enumerate(mapped.targets):
            values[t.input_index] = scratch[i]
            stamps[t.input_index] = now_s
        self.message_stamps_s[mapped.message_index] = now_s
        self.counters.decoded += 1
        return True

    def _compile_ingest(self, message: Message, mapped: MappedMessage, decoded: list[str]
                        ) -> Callable[[bytes | bytearray, float], bool]:
        """One generated function per message: DLC, checksum, bit extraction, DBC range,
        scaling, finiteness, plausibility, counter, store — the generic path of :meth:`ingest`
        fused, with every constant inlined. Same semantics (a property test compares them)."""
        idx = mapped.message_index
        fields = [field_layout(message, message.get_signal_by_name(n)) for n in decoded]
        lines = ["def fast(data, now):"]

        def reject(reason: str) -> str:
            return f"C.{reason} += 1; REJ[{idx}] = now; return False"

        lines.append(f"    if len(data) != {mapped.length}: {reject('wrong_dlc')}")
        if mapped.orion_checksum:
            lines.append(
                f"    if ({mapped.frame_id} + {mapped.length} + sum(data[:-1])) & 255 != data[-1]:"
                f" {reject('bad_checksum')}"
            )
        if any(not f.big_endian for f in fields):
            lines.append("    le = int.from_bytes(data, 'little')")
        if any(f.big_endian for f in fields):
            lines.append("    be = int.from_bytes(data, 'big')")
        for i, f in enumerate(fields):
            src = "be" if f.big_endian else "le"
            lines.append(f"    r{i} = ({src} >> {f.shift}) & {(1 << f.length) - 1}")
            if f.signed:
                lines.append(f"    if r{i} & {1 << (f.length - 1)}: r{i} -= {1 << f.length}")
        for i, t in enumerate(mapped.targets):
            if t.signed_bits:
                lines.append(
                    f"    if r{i} >= {1 << (t.signed_bits - 1)}: r{i} -= {1 << t.signed_bits}"
                )
            lines.append(f"    v{i} = r{i} * {fields[i].scale!r} + {fields[i].offset!r}")
            if not t.signed_bits:
                lines.append(
                    f"    if not ({t.dbc_min!r} <= v{i} <= {t.dbc_max!r}):"
                    f" {reject('out_of_dbc_range')}"
                )
            if t.quad_index >= 0:
                q = t.quad_index
                lines.append(
                    f"    v{i} = hypot(v{i}, r{q} * {fields[q].scale!r} + {fields[q].offset!r})"
                )
            lines.append(f"    s{i} = {t.sign!r} * (v{i} * {t.scale!r} + {t.offset!r})")
            lines.append(f"    if s{i} - s{i} != 0.0: {reject('not_finite')}")
            lines.append(
                f"    if not ({t.si_min!r} <= s{i} <= {t.si_max!r}): {reject('implausible')}"
            )
        if mapped.counter_modulus:
            c = mapped.counter_index
            lines += [
                f"    c = int(r{c} * {fields[c].scale!r} + {fields[c].offset!r})",
                "    last = M.last_counter",
                f"    if c == last: {reject('repeated_counter')}",
                f"    if last >= 0 and c != (last + 1) % {mapped.counter_modulus}:"
                " C.counter_jumps += 1",
                "    M.last_counter = c",
            ]
        for i, t in enumerate(mapped.targets):
            lines.append(f"    V[{t.input_index}] = s{i}; T[{t.input_index}] = now")
        lines += [f"    MS[{idx}] = now", "    C.decoded += 1", "    return True"]
        namespace: dict[str, object] = {
            "C": self.counters, "REJ": self.message_rejected_s, "MS": self.message_stamps_s,
            "V": self.snapshot.values, "T": self.snapshot.stamps_s, "M": mapped,
            "hypot": math.hypot, "inf": math.inf,
        }
        exec("\n".join(lines), namespace)  # source built from numbers and fixed names only
        return namespace["fast"]  # type: ignore[return-value]

    def shift_stamps(self, delta_s: float) -> None:
        """Move every receive time by ``delta_s`` (after the clock jumped by that much), so
        ages are preserved across the jump and a stale message cannot look fresh."""
        for k, t in enumerate(self.message_stamps_s):
            self.message_stamps_s[k] = t + delta_s
        stamps = self.snapshot.stamps_s
        for k, t in enumerate(stamps):
            stamps[k] = t + delta_s

    def stale_messages(self, now_s: float) -> list[MappedMessage]:
        """Messages older than their timeout at ``now_s`` (allocates: not for every tick)."""
        return [
            m for m in self.messages if now_s - self.message_stamps_s[m.message_index] > m.timeout_s
        ]


_ok = "ok"


def _as_signed(value: float, t: _Target) -> float:
    """Reinterpret a decoded value's raw integer as two's complement of ``t.signed_bits``."""
    raw = round((value - t.dbc_offset) / t.dbc_scale)
    if raw >= 1 << (t.signed_bits - 1):
        raw -= 1 << t.signed_bits
    return raw * t.dbc_scale + t.dbc_offset


def _cantools_decoder(
    message: Message, signals: list[str]
) -> Callable[[bytes | bytearray], tuple[float, ...]]:
    """cantools' decode of ``signals``: for messages the compiled codec does not handle."""

    def decode(data: bytes | bytearray) -> tuple[float, ...]:
        decoded = cast(
            dict[str, float], message.decode(bytes(data), decode_choices=False, scaling=True)
        )
        return tuple(float(decoded[s]) for s in signals)

    return decode
