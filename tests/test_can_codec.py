"""The compiled codecs agree with cantools on every message of our DBCs (and reference DBCs)."""

from __future__ import annotations

import functools
from collections.abc import Iterator
from pathlib import Path

import pytest
from cantools.database.can import Message
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.can_codec import NotCompilable, compile_decoder, compile_encoder
from tests.can_helpers import decode_signals, load_dbc
from tests.conftest import REPO, shared_dir

OUR_DBCS = sorted((REPO / "dbc").glob("*.dbc"))


def _messages(paths: list[Path], strict: bool = True) -> Iterator[pytest.ParameterSet]:
    for path in paths:
        for m in load_dbc(path, strict).messages:
            yield pytest.param(m, id=f"{path.stem}:{m.name}")


@pytest.mark.parametrize("message", list(_messages(OUR_DBCS)))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_decoder_matches_cantools_on_random_frames(message: Message, data: st.DataObject) -> None:
    names = [s.name for s in message.signals]
    decode = compile_decoder(message, names)
    frame = data.draw(st.binary(min_size=message.length, max_size=message.length))
    ref = decode_signals(message, frame, decode_choices=False, scaling=True)
    got = decode(frame)
    for name, value in zip(names, got, strict=True):
        assert value == pytest.approx(float(ref[name]), rel=1e-12, abs=1e-9), name


@pytest.mark.parametrize("message", list(_messages(OUR_DBCS)))
def test_encoder_round_trips_and_saturates(message: Message) -> None:
    names = [s.name for s in message.signals]
    encode = compile_encoder(message, names)
    decode = compile_decoder(message, names)
    mid = [((s.minimum or 0) + (s.maximum or 0)) / 2 for s in message.signals]
    back = decode(encode(mid))
    for s, v, b in zip(message.signals, mid, back, strict=True):
        assert b == pytest.approx(v, abs=abs(s.scale))
    # Far beyond the range saturates at the DBC maximum/minimum instead of wrapping.
    high = decode(encode([1e12] * len(names)))
    low = decode(encode([-1e12] * len(names)))
    for s, h, lo in zip(message.signals, high, low, strict=True):
        if s.maximum is not None:
            assert h == pytest.approx(float(s.maximum), abs=abs(s.scale)), s.name
        if s.minimum is not None:
            assert lo == pytest.approx(float(s.minimum), abs=abs(s.scale)), s.name
    nan = decode(encode([float("nan")] * len(names)))
    for s, v in zip(message.signals, nan, strict=True):
        if s.minimum is not None:
            assert v == pytest.approx(float(s.minimum), abs=abs(s.scale)), s.name


def test_reference_dbcs_decode_like_cantools(reference_dir: Path) -> None:
    paths = sorted(reference_dir.glob("dbc/**/*.dbc")) + sorted(
        reference_dir.glob("can-logs/**/*.dbc")
    )
    checked = skipped = 0
    for path in paths:
        try:
            db = load_dbc(path, strict=False)
        except Exception:
            continue
        for m in db.messages:
            names = [s.name for s in m.signals]
            if not names:
                continue
            try:
                decode = compile_decoder(m, names)
            except NotCompilable:
                skipped += 1
                continue
            frame = bytes((i * 37 + 11) & 0xFF for i in range(m.length))
            ref = decode_signals(m, frame, decode_choices=False, scaling=True)
            for name, value in zip(names, decode(frame), strict=True):
                assert value == pytest.approx(float(ref[name]), rel=1e-9, abs=1e-9)
            checked += 1
    assert checked > 100, (checked, skipped)
    assert shared_dir("reference").is_dir()


def _half_step(lo: float, step: float, k: int) -> float:
    """The value half a quantisation step above ``lo`` + k steps."""
    return lo + (k + 0.5) * step


@pytest.mark.parametrize("message", list(_messages(OUR_DBCS)))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_native_and_generated_encoders_agree_bit_for_bit(
        message: Message, data: st.DataObject) -> None:
    """The two encoder forms (native when compiled, generated when interpreted) give the same
    payload on any float input (and ints up to 2^53): half-steps, out of range, NaN, ±inf."""
    from controller.can_codec import generated_encoder, native_encoder

    names = [s.name for s in message.signals]
    toward_zero = names[::2]
    values = []
    for s in message.signals:
        step = float(s.scale)
        lo = float(s.minimum if s.minimum is not None else -1e6)
        hi = float(s.maximum if s.maximum is not None else 1e6)
        half = st.integers(-3, 3).map(functools.partial(_half_step, lo, step))
        values.append(data.draw(st.one_of(
            st.floats(lo - 10 * step, hi + 10 * step), half, st.integers(-5, 5),
            st.sampled_from([float("nan"), float("inf"), -float("inf"), -0.0]))))
    for as_int in (False, True):
        gen = generated_encoder(message, names, toward_zero, as_int)
        nat = native_encoder(message, names, toward_zero, as_int)
        assert nat(values) == gen(values)  # type: ignore[operator]
