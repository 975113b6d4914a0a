"""The fast candump reader/writer and the stepped replay loop against the plain ways.

The reader is compared with a line-by-line parse of the same format (python-can's reader for the
frames it reads); the writer's batch methods with python-can's ``CanutilsLogWriter``; the
stepped replay of raw tuples with the replay of :class:`can.Message` objects.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from controller.config.loader import load_settings
from controller.errors import DataError
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.replay import candump
from sim_harness.replay.candump import CandumpWriter, read_candump
from sim_harness.replay.engine import LimitSummary, replay_stepped
from sim_harness.replay.readers import read_frames, read_log
from tests.conftest import CONFIG_ET17 as CONFIG
from tests.conftest import REPO

GOLDEN_IN = REPO / "tests" / "data" / "golden_input.log"


def test_reader_agrees_with_python_can_on_the_golden_log() -> None:
    ours = list(read_candump(GOLDEN_IN))
    theirs = [(m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data))
              for m in can.LogReader(str(GOLDEN_IN))]
    assert ours == theirs and len(ours) > 1000


def test_reader_line_numbers_across_blocks_and_caches(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(candump, "_READ_HINT_BYTES", 64)  # many small blocks
    monkeypatch.setattr(candump, "_MAX_IDENTS", 3)  # the ID cache is cleared often
    lines = ["# comment", ""]
    want = []
    for k in range(40):
        ident = f"{k % 7:03X}" if k % 2 else f"{0x1000 + k:08X}"
        lines.append(f"({k // 3}.500000) can0 {ident}#{k:02X}0A R")
        want.append((k // 3 + 0.5, int(ident, 16), len(ident) == 8, bytes([k, 10])))
    lines += ["(20.000000) can0 123#R T", "(20.000000) can0 20000080#0000 R",
              "(21.000000) can0 7FF##1AABB R"]
    want.append((21.0, 0x7FF, False, b"\xaa\xbb"))
    p = tmp_path / "a.log"
    p.write_text("\n".join(lines) + "\n")
    assert list(read_candump(p)) == want
    bad = [*lines[:30], "(22.000000) can0 12#ZZ R", *lines[30:]]
    p.write_text("\n".join(bad) + "\n")
    with pytest.raises(DataError, match=r"a\.log:31: not a candump frame line"):
        list(read_candump(p))
    for text in ("(1.0) can0 123\n", "1.0 can0 123#00\n", "(1.0) can0\n", "(x) c 1#00\n",
                 "(1.0) can0 -1#00\n", "(1.0) c 1#0 0\n"):
        p.write_text("(0.5) can0 001#00 R\n" + text)
        with pytest.raises(DataError, match=r":2: not a candump frame line"):
            list(read_candump(p))


def _messages() -> list[can.Message]:
    out = []
    for k in range(300):
        t = 0.01 * k if k != 5 else 0.0  # one stamp below the first: python-can's floor
        out.append(can.Message(timestamp=t, arbitration_id=0x6B0, data=bytes([k & 255, 1]),
                               channel="can0"))
        out.append(can.Message(timestamp=t, arbitration_id=0x2014, is_extended_id=True,
                               data=bytes(8), is_rx=False, channel=None))
        out.append(can.Message(timestamp=t, arbitration_id=0x300, data=b"", channel=1))
    out.append(can.Message(timestamp=4.0, arbitration_id=0x123, is_remote_frame=True))
    out.append(can.Message(timestamp=4.0, arbitration_id=0x12, is_fd=True, data=bytes(12)))
    return out


def test_writer_batches_are_python_can_lines(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(candump, "_WRITE_LINES", 7)  # flushes between batches
    msgs = _messages()
    ref = can.io.CanutilsLogWriter(str(tmp_path / "ref.log"), channel="vcan0")
    for m in msgs:
        ref.on_message_received(m)
    ref.stop()
    with CandumpWriter(tmp_path / "a.log") as w:
        for m in msgs:
            w.on_message_received(m)
    with CandumpWriter(tmp_path / "b.log") as w:
        w.write_messages(msgs[:100])
        w.write_messages(msgs[100:])
    expected = (tmp_path / "ref.log").read_text()
    assert (tmp_path / "a.log").read_text() == expected
    assert (tmp_path / "b.log").read_text() == expected
    # raw fields on the default channel: the lines of the same messages with channel None
    plain = [m for m in msgs if not (m.is_remote_frame or m.is_fd)]
    ref = can.io.CanutilsLogWriter(str(tmp_path / "ref2.log"), channel="can0")
    with CandumpWriter(tmp_path / "c.log", channel="can0") as w:
        for m in plain:
            ref.on_message_received(can.Message(
                timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                is_extended_id=m.is_extended_id, data=m.data, is_rx=m.is_rx))
            w.write_frames(m.timestamp, [(m.arbitration_id, m.is_extended_id, m.data)], m.is_rx)
    ref.stop()
    assert (tmp_path / "c.log").read_text() == (tmp_path / "ref2.log").read_text()


def test_stepped_replay_of_tuples_equals_replay_of_messages(tmp_path: Path) -> None:
    settings = load_settings(CONFIG)
    db = load_settings_dbc(settings)
    runs = []
    for frames in (read_frames(GOLDEN_IN), read_log(GOLDEN_IN)):
        out: list[tuple[float, int, bytes]] = []
        ticks: list[float] = []

        def sink(m: can.Message, out: list[tuple[float, int, bytes]] = out) -> None:
            out.append((m.timestamp, m.arbitration_id, bytes(m.data)))

        s = replay_stepped(Controller(settings, db), frames, sink, LimitSummary(),
                           duration_s=3.0, on_tick=ticks.append)
        runs.append((out, ticks, s))
    (out_a, ticks_a, a), (out_b, ticks_b, b) = runs
    assert out_a == out_b and ticks_a == ticks_b and a == b
    assert a.frames_out == len(out_a) and a.ticks == len(ticks_a)
    assert 2.9 < a.duration_s < 3.2 and a.frames_in > 0
    assert set(a.time_by_reason_s) and abs(sum(a.time_by_reason_s.values()) - a.duration_s) < 1e-9


def test_stepped_replay_writes_a_candump_sink_per_tick_with_the_same_bytes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``replay_stepped`` hands a tick's frames over in one call (``on_tick_outputs``, the
    writer's write_messages) or one by one (``on_output``): both files are the same bytes."""
    monkeypatch.setattr(candump, "_WRITE_LINES", 5)  # flushes inside and between ticks
    settings = load_settings(CONFIG)
    db = load_settings_dbc(settings)
    paths = []
    for batched in (True, False):
        path = tmp_path / f"out_{batched}.log"
        w = CandumpWriter(path, settings.bus.channel)
        if batched:
            s = replay_stepped(Controller(settings, db), read_frames(GOLDEN_IN), None,
                               LimitSummary(), duration_s=3.0,
                               on_tick_outputs=w.write_messages)
        else:
            s = replay_stepped(Controller(settings, db), read_frames(GOLDEN_IN),
                               w.on_message_received, LimitSummary(), duration_s=3.0)
        w.stop()
        assert s.frames_out > 100
        paths.append(path)
    assert paths[0].read_bytes() == paths[1].read_bytes()
