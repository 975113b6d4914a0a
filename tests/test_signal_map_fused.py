"""The fused per-message ingest functions behave exactly like the generic path."""

from __future__ import annotations

import can
from cantools.database.can import Database
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config.settings import Settings
from controller.runtime.signal_map import SignalMap
from sim_harness.frames import FrameFactory

_IDS = [0x6B0, 0x6B1, 0x6B2, 0x2014, 0x2114, 0x2214, 0x2015, 0x2115, 0x2215, 0x310, 0x123]


@settings(max_examples=300, deadline=None)
@given(frames=st.lists(st.tuples(st.sampled_from(_IDS), st.binary(min_size=0, max_size=8)),
                       min_size=1, max_size=20))
def test_fused_equals_generic(et17_settings: Settings, et17_db: Database,
                              frames: list[tuple[int, bytes]]) -> None:
    fused = SignalMap(et17_settings, et17_db, compiled=True)
    generic = SignalMap(et17_settings, et17_db, compiled=False)
    assert all(m.fast is not None for m in fused.messages)
    ff = FrameFactory(et17_settings, et17_db)
    # Mix valid frames in, so that the accept path is exercised too.
    good = [ff.bms_pack_state(0.0, 12.5, 560.0, 80.0), ff.inverter_current(0.0, "RR", 99.0, 7.0)]
    for k, (arb, data) in enumerate(frames):
        msg = good[k % 2] if k % 3 == 0 else can.Message(arbitration_id=arb, data=data,
                                                         is_extended_id=arb > 0x7FF)
        a = fused.ingest(msg.arbitration_id, msg.is_extended_id, msg.data, float(k))
        b = generic.ingest(msg.arbitration_id, msg.is_extended_id, msg.data, float(k))
        assert a == b
    assert fused.counters == generic.counters
    assert fused.snapshot.stamps_s == generic.snapshot.stamps_s
    assert [repr(v) for v in fused.snapshot.values] == [repr(v) for v in generic.snapshot.values]
    assert fused.message_stamps_s == generic.message_stamps_s
    assert fused.message_rejected_s == generic.message_rejected_s
