"""Compiled CAN signal codecs for the hot path, built from cantools message definitions.

cantools decodes every signal of a message (≈ 3.5 µs a frame here); the loop needs only the mapped
ones. :func:`compile_decoder` generates one straight-line function per message that extracts just
the requested signals with integer shifts and masks; :func:`compile_encoder` does the reverse for
our output frames, saturating each value to its DBC range instead of letting it wrap. Both are
checked against cantools when they are built (and by property tests), so they cannot silently
disagree with the DBC. Float (IEEE) and multiplexed signals are not compiled: callers fall back to
cantools for those messages.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

from cantools.database.can import Message, Signal

DecodeFn = Callable[[bytes | bytearray], tuple[float, ...]]
EncodeFn = Callable[[Sequence[float]], bytes]
#: The payload as one little-endian integer (byte k = bits 8k..8k+7), for callers that add a
#: checksum byte before converting to bytes once.
EncodeIntFn = Callable[[Sequence[float]], int]


class NotCompilable(ValueError):
    """The message uses a feature the compiled codec does not handle (float or multiplexed)."""


@dataclass(frozen=True)
class FieldLayout:
    """Where a signal's raw bits sit in the frame read as one integer."""

    big_endian: bool
    shift: int
    length: int
    signed: bool
    scale: float
    offset: float
    raw_min: int
    raw_max: int


def field_layout(message: Message, signal: Signal) -> FieldLayout:
    """The bit layout, range and scaling of ``signal`` in ``message`` (raises NotCompilable for
    float, multiplexed or out-of-frame signals)."""
    if signal.is_float:
        raise NotCompilable(f"{message.name}.{signal.name} is an IEEE float signal")
    if signal.multiplexer_ids or signal.is_multiplexer:
        raise NotCompilable(f"{message.name}.{signal.name} is multiplexed")
    n = message.length
    if signal.byte_order == "little_endian":
        shift = signal.start
        big = False
    else:
        msb = (n - 1 - signal.start // 8) * 8 + signal.start % 8
        shift = msb - signal.length + 1
        big = True
    if shift < 0 or shift + signal.length > 8 * n:
        raise NotCompilable(f"{message.name}.{signal.name} does not fit the frame")
    if signal.is_signed:
        lo, hi = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        lo, hi = 0, (1 << signal.length) - 1
    scale = float(signal.scale)
    offset = float(signal.offset)
    # Saturate to the DBC's physical range where it is given (never wider than the bits allow).
    bit_lo, bit_hi = lo, hi
    if signal.minimum is not None and scale > 0:
        lo = max(lo, math.ceil((float(signal.minimum) - offset) / scale - 1e-9))
    if signal.maximum is not None and scale > 0:
        hi = min(hi, math.floor((float(signal.maximum) - offset) / scale + 1e-9))
    if lo > hi:  # a DBC range outside what the bits can hold: saturate to the bits
        lo, hi = bit_lo, bit_hi
    return FieldLayout(big, shift, signal.length, bool(signal.is_signed), scale, offset, lo, hi)


def raw_value_lines(f: FieldLayout, value: str, target: str, rounding: str = "round"
                    ) -> list[str]:
    """Generated-code lines (4-space indent) setting ``target`` to the raw value of the physical
    expression ``value``: (value − offset) / scale (no-op terms left out), rounded with
    ``rounding`` ("round" or "int", toward zero) and saturated to the field's range; NaN → the
    range minimum. Shared by every generated encoder, so they cannot disagree."""
    expr = value
    if f.offset != 0.0:
        expr = f"({expr} - {f.offset!r})"
    if f.scale != 1.0:
        expr = f"{expr} / {f.scale!r}"
    return [
        f"    x = {expr}",
        f"    {target} = {f.raw_min} if x != x or x <= {f.raw_min} else"
        f" ({f.raw_max} if x >= {f.raw_max} else {rounding}(x))",
    ]


def compile_decoder(message: Message, signal_names: Sequence[str]) -> DecodeFn:
    """Return ``decode(data) -> (physical values...)`` for ``signal_names`` of ``message``.

    ``data`` must be exactly ``message.length`` bytes (callers check the DLC first). Raises
    :class:`NotCompilable` when the compiled function would disagree with cantools (e.g.
    overlapping signals): callers then decode with cantools.
    """
    fields = [field_layout(message, message.get_signal_by_name(name)) for name in signal_names]
    lines = ["def decode(data):"]
    if any(not f.big_endian for f in fields):
        lines.append("    le = int.from_bytes(data, 'little')")
    if any(f.big_endian for f in fields):
        lines.append("    be = int.from_bytes(data, 'big')")
    outs = []
    for i, f in enumerate(fields):
        src = "be" if f.big_endian else "le"
        mask = (1 << f.length) - 1
        lines.append(f"    r{i} = ({src} >> {f.shift}) & {mask}")
        if f.signed:
            lines.append(f"    if r{i} & {1 << (f.length - 1)}: r{i} -= {1 << f.length}")
        outs.append(f"r{i} * {f.scale!r} + {f.offset!r}")
    lines.append(f"    return ({', '.join(outs)},)")
    namespace: dict[str, object] = {}
    exec("\n".join(lines), namespace)  # source built from numbers only
    decode: DecodeFn = namespace["decode"]  # type: ignore[assignment]
    _verify_decoder(message, signal_names, decode)
    return decode


def compile_encoder(
    message: Message, signal_names: Sequence[str] | None = None, toward_zero: Sequence[str] = ()
) -> EncodeFn:
    """Return ``encode(values) -> bytes`` taking physical values in ``signal_names`` order.

    Signals of the message not named are sent as raw 0. Values are rounded to the nearest raw step
    (toward zero for the signals in ``toward_zero``: a published limit is never rounded above the
    computed one) and saturated to the DBC range; NaN becomes the range minimum.
    """
    names = [s.name for s in message.signals] if signal_names is None else list(signal_names)
    encode = cast(EncodeFn, _compile_encoder(message, names, toward_zero, as_int=False))
    _verify_encoder(message, names, encode)
    return encode


def compile_encoder_int(
    message: Message, signal_names: Sequence[str], toward_zero: Sequence[str] = ()
) -> EncodeIntFn:
    """:func:`compile_encoder` returning the payload as a little-endian integer."""
    names = list(signal_names)
    encode = cast(EncodeIntFn, _compile_encoder(message, names, toward_zero, as_int=True))
    n = message.length
    _verify_encoder(message, names, lambda values: encode(values).to_bytes(n, "little"))
    return encode


#: True when this module runs compiled (mypyc): the encoders are then bound methods of native
#: :class:`_PackedFields` objects, faster than generated functions, which ``exec`` builds and
#: which always run interpreted; interpreted, the generated functions are the faster ones.
RUNS_COMPILED = not __file__.endswith(".py")


@dataclass(frozen=True)
class _EncodeField:
    """One encoded signal: where its raw bits go and how a physical value becomes them."""

    big_endian: bool
    shift: int
    #: the bits of a field that can hold a negative raw value (0: no mask needed)
    mask: int
    scale: float
    offset: float
    raw_min: int
    raw_max: int
    toward_zero: bool


class _PackedFields:
    """The native encoder: the same arithmetic as the generated one (:func:`raw_value_lines`),
    term by term, in a loop over the fields."""

    def __init__(self, fields: list[_EncodeField], length: int) -> None:
        self.fields = fields
        self.length = length
        self.has_big_endian = any(f.big_endian for f in fields)

    def payload(self, values: Sequence[float]) -> int:
        """The payload as a little-endian integer."""
        le = 0
        be = 0
        for i, f in enumerate(self.fields):
            x: float = values[i]
            if f.offset != 0.0:
                x = x - f.offset
            if f.scale != 1.0:
                x = x / f.scale
            if x != x or x <= f.raw_min:
                r = f.raw_min
            elif x >= f.raw_max:
                r = f.raw_max
            elif f.toward_zero:
                r = int(x)
            else:
                r = round(x)
            if f.mask:
                r &= f.mask
            if f.big_endian:
                be |= r << f.shift
            else:
                le |= r << f.shift
        if self.has_big_endian:
            le |= int.from_bytes(be.to_bytes(self.length, "big"), "little")
        return le


    def frame(self, values: Sequence[float]) -> bytes:
        """The payload as the frame's bytes."""
        return self.payload(values).to_bytes(self.length, "little")


def _compile_encoder(
    message: Message, names: list[str], toward_zero: Sequence[str], as_int: bool
) -> object:
    if RUNS_COMPILED:
        return native_encoder(message, names, toward_zero, as_int)
    return generated_encoder(message, names, toward_zero, as_int)


def native_encoder(message: Message, names: list[str], toward_zero: Sequence[str], as_int: bool
                   ) -> EncodeFn | EncodeIntFn:
    """The encoder as a native object (the choice when this module runs compiled)."""
    fields = [field_layout(message, message.get_signal_by_name(name)) for name in names]
    native = [_EncodeField(f.big_endian, f.shift, (1 << f.length) - 1 if f.raw_min < 0 else 0,
                           f.scale, f.offset, f.raw_min, f.raw_max, name in toward_zero)
              for f, name in zip(fields, names, strict=True)]
    n = message.length
    packed = _PackedFields(native, n)
    return packed.payload if as_int else packed.frame


def generated_encoder(
    message: Message, names: list[str], toward_zero: Sequence[str], as_int: bool
) -> object:
    """The encoder as a generated straight-line function (the choice when interpreted)."""
    fields = [field_layout(message, message.get_signal_by_name(name)) for name in names]
    n = message.length
    has_be = any(f.big_endian for f in fields)
    lines = ["def encode(values):", "    le = 0"]
    if has_be:
        lines.append("    be = 0")
    for i, f in enumerate(fields):
        rounding = "int" if names[i] in toward_zero else "round"
        lines += raw_value_lines(f, f"values[{i}]", "r", rounding)
        dest = "be" if f.big_endian else "le"
        # A raw value in [0, 2^length) needs no mask (only a negative raw does).
        raw = f"(r & {(1 << f.length) - 1})" if f.raw_min < 0 else "r"
        lines.append(f"    {dest} |= {raw} << {f.shift}" if f.shift else f"    {dest} |= {raw}")
    if has_be:
        lines.append(f"    le |= int.from_bytes(be.to_bytes({n}, 'big'), 'little')")
    lines.append("    return le" if as_int else f"    return le.to_bytes({n}, 'little')")
    namespace: dict[str, object] = {}
    exec("\n".join(lines), namespace)  # source built from numbers only
    return namespace["encode"]


def _probe_values(message: Message, names: Sequence[str]) -> list[list[float]]:
    """In-range physical values (low edge, inside, high edge) of ``names`` for verification."""
    sets: list[list[float]] = []
    for frac in (0.0, 0.37, 1.0):
        values = []
        for name in names:
            f = field_layout(message, message.get_signal_by_name(name))
            raw = f.raw_min + round((f.raw_max - f.raw_min) * frac)
            values.append(raw * f.scale + f.offset)
        sets.append(values)
    return sets


def _byte_patterns(length: int) -> list[bytes]:
    return [
        bytes(length),
        bytes([0xFF] * length),
        bytes([0x55, 0xAA] * 4)[:length],
        bytes((i * 37 + 11) & 0xFF for i in range(length)),
    ]


def _verify_decoder(message: Message, names: Sequence[str], decode: DecodeFn) -> None:
    for data in _byte_patterns(message.length):
        ref = cast(dict[str, float], message.decode(data, decode_choices=False, scaling=True))
        for name, value in zip(names, decode(data), strict=True):
            expected = float(ref[name])
            if not math.isclose(value, expected, rel_tol=1e-12, abs_tol=1e-9):
                raise NotCompilable(
                    f"compiled decoder disagrees with cantools on {message.name}.{name}"
                )


def _verify_encoder(message: Message, names: Sequence[str], encode: EncodeFn) -> None:
    for values in _probe_values(message, names):
        ref = cast(
            dict[str, float], message.decode(encode(values), decode_choices=False, scaling=True)
        )
        for name, value in zip(names, values, strict=True):
            scale = abs(float(message.get_signal_by_name(name).scale))
            if abs(float(ref[name]) - value) > scale + 1e-9:
                raise NotCompilable(
                    f"compiled encoder disagrees with cantools on {message.name}.{name}"
                )
