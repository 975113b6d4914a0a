"""Positional ``struct`` encoders for the simulator's input frames (the per-tick frame building).

:func:`controller.can_codec.compile_encoder` takes a sequence and assembles the payload with
shifts; the plant sends the same seven messages 5–6 times a tick, so here each message whose
signals are whole bytes of one byte order gets ``encode(v0, v1, ...) -> bytes``: the same
raw-value arithmetic per signal (``(v − offset)/scale``, NaN → minimum, saturation at the DBC
range, ``round``), signals fixed for the simulator folded in as constants, one
``struct.Struct.pack``. Every encoder is checked against the compiled one when it is built (edge,
rounding, out-of-range and NaN probes; a test adds random values); a message the struct path
cannot express, or a mismatch, falls back to the compiled encoder.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping, Sequence

from cantools.database.can import Message

from controller.can_codec import EncodeFn, compile_encoder, field_layout, raw_value_lines

#: ``encode(*values) -> payload`` with the values of the non-constant signals, in order.
PositionalEncodeFn = Callable[..., bytes]

_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
          (32, False): "I", (32, True): "i"}


def _constant_raws(message: Message, constants: Mapping[str, float]) -> dict[str, int]:
    """The raw value of each constant signal, by the encoders' shared arithmetic
    (:func:`controller.can_codec.raw_value_lines`), evaluated once."""
    names = list(constants)
    lines = ["def raws():"]
    for i, name in enumerate(names):
        f = field_layout(message, message.get_signal_by_name(name))
        lines += raw_value_lines(f, repr(float(constants[name])), f"r{i}")
    lines.append(f"    return [{', '.join(f'r{i}' for i in range(len(names)))}]")
    namespace: dict[str, object] = {}
    exec("\n".join(lines), namespace)  # source built from numbers only
    raws = namespace["raws"]()  # type: ignore[operator]
    return dict(zip(names, raws, strict=True))


def _struct_source(message: Message, names: Sequence[str],
                   constants: Mapping[str, float]) -> tuple[str, str] | None:
    """(function source, struct format) or None when the layout needs the compiled encoder."""
    n = message.length
    fields = {s.name: field_layout(message, s) for s in message.signals}
    if set(names) | set(constants) != set(fields) or set(names) & set(constants):
        return None
    orders = {f.big_endian for f in fields.values()}
    if len(orders) != 1:
        return None
    big = orders.pop()
    const_raw = _constant_raws(message, constants)
    slots: list[tuple[int, str, str]] = []  # (byte offset, struct code, expression)
    for name, f in fields.items():
        code = _CODES.get((f.length, f.raw_min < 0))
        if code is None or f.shift % 8:
            return None
        offset = (8 * n - f.shift - f.length) // 8 if big else f.shift // 8
        expr = repr(const_raw[name]) if name in constants else f"r{names.index(name)}"
        slots.append((offset, code, expr))
    slots.sort()
    fmt = ">" if big else "<"
    pos = 0
    for offset, code, _ in slots:
        if offset < pos:
            return None  # overlapping signals
        fmt += "x" * (offset - pos) + code
        pos = offset + struct.calcsize(code)
    if pos > n:
        return None
    fmt += "x" * (n - pos)
    args = ", ".join(f"v{i}" for i in range(len(names)))
    lines = [f"def encode({args}):"]
    for i, name in enumerate(names):
        lines += raw_value_lines(fields[name], f"v{i}", f"r{i}")
    lines.append(f"    return pack({', '.join(e for _, _, e in slots)})")
    return "\n".join(lines), fmt


def _probes(message: Message, names: Sequence[str]) -> list[list[float]]:
    """Per signal: both range ends, just outside them, half-step rounding cases, NaN, ±inf."""
    per_signal = []
    for name in names:
        f = field_layout(message, message.get_signal_by_name(name))
        lo = f.raw_min * f.scale + f.offset
        hi = f.raw_max * f.scale + f.offset
        mid = (f.raw_min + (f.raw_max - f.raw_min) // 3) * f.scale + f.offset
        per_signal.append([lo, hi, mid, mid + 0.5 * f.scale, mid - 0.5 * f.scale,
                           mid + 0.49 * f.scale, lo - f.scale, hi + f.scale, math.nan,
                           math.inf, -math.inf, 0.0, -0.0])
    sets = [list(v) for v in zip(*per_signal, strict=True)]
    # and every signal at its own probes with the others fixed (catches position mix-ups)
    for i, probes in enumerate(per_signal):
        for v in probes:
            base = [p[2] for p in per_signal]
            base[i] = v
            sets.append(base)
    return sets


def compile_struct_encoder(message: Message, names: Sequence[str],
                           constants: Mapping[str, float] | None = None,
                           reference: EncodeFn | None = None) -> PositionalEncodeFn:
    """``encode(*values)`` for the signals ``names`` (the others take ``constants``; a signal
    must be in exactly one of them) — the bytes of ``reference`` (default
    ``compile_encoder(message)``, every signal in DBC order) on the full value list."""
    consts = dict(constants or {})
    order = [s.name for s in message.signals]
    if reference is None:
        reference = compile_encoder(message, order)

    def full(values: Sequence[float]) -> list[float]:
        given = dict(zip(names, values, strict=True))
        return [given[s] if s in given else consts[s] for s in order]

    built = _struct_source(message, names, consts)
    if built is not None:
        source, fmt = built
        namespace: dict[str, object] = {"pack": struct.Struct(fmt).pack}
        exec(source, namespace)  # source built from numbers and signal positions only
        encode: PositionalEncodeFn = namespace["encode"]  # type: ignore[assignment]
        if all(encode(*v) == reference(full(v)) for v in _probes(message, names)):
            return encode

    def fallback(*values: float) -> bytes:
        return reference(full(values))

    return fallback

