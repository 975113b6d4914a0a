"""The fast candump writer is byte-identical to python-can's; the fast reader reads it back."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.errors import DataError
from sim_harness.replay.candump import CandumpWriter, read_candump

messages = st.builds(
    lambda arb, ext, data, rx, ts: can.Message(
        arbitration_id=arb if ext else arb & 0x7FF,
        is_extended_id=ext,
        data=data,
        is_rx=rx,
        timestamp=ts,
        channel="can0",
    ),
    st.integers(0, 2**29 - 1),
    st.booleans(),
    st.binary(max_size=8),
    st.booleans(),
    st.floats(0, 1e6, allow_nan=False),
)


@settings(max_examples=50, deadline=None)
@given(msgs=st.lists(messages, max_size=40))
def test_writer_matches_python_can_and_reads_back(
        tmp_path_factory: pytest.TempPathFactory, msgs: list[can.Message]) -> None:
    d: Path = tmp_path_factory.mktemp("cd")
    ours, theirs = d / "ours.log", d / "theirs.log"
    with CandumpWriter(ours) as w:
        for m in msgs:
            w.on_message_received(m)
    ref = can.io.CanutilsLogWriter(str(theirs))
    for m in msgs:
        ref.on_message_received(m)
    ref.stop()
    assert ours.read_text() == theirs.read_text()
    back = list(read_candump(ours))
    assert [(a, e, bytes(dt)) for _, a, e, dt in back] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in msgs
    ]


def test_reader_skips_error_and_remote_and_rejects_garbage(tmp_path: Path) -> None:
    p = tmp_path / "x.log"
    p.write_text(
        "(1.000000) can0 123#R T\n(1.5) can0 20000080# \n(2.000000) can0 1F334455#0102 R\n"
    )
    assert list(read_candump(p)) == [(2.0, 0x1F334455, True, b"\x01\x02")]
    p.write_text("(1.0) can0 123#0G\n")
    with pytest.raises(DataError, match=":1: not a candump frame line"):
        list(read_candump(p))
