"""Loose regression bounds on the zenoh benchmark (``sim_harness.bench_zenoh``): the three
transports measured side by side, the zenoh interface losing nothing. The budgets themselves are
printed by the benchmark, never asserted (the VM stalls tens of ms a few times a second)."""

from __future__ import annotations

import pytest

from sim_harness import bench_zenoh


@pytest.mark.timeout(300)
def test_bench_measures_all_three_side_by_side_and_zenoh_loses_nothing() -> None:
    record = bench_zenoh.compare(pings=200, flood_s=1.0)
    assert record["errors"] == {}, record["errors"]
    z = record["transports"]["zenoh"]
    assert z["pings"] == 200 and z["ping_timeouts"] == 0
    assert z["flood_sent"] > 1000 and z["flood_lost"] == 0
    assert z["receiver_counters"]["dropped_frames"] == 0
    assert z["receiver_counters"]["lost_frames"] == 0
    assert z["rtt_median_us"] < 20_000  # loose: a regression to tens of ms, not the budget
    assert z["delivered_frames_per_s"] > 1000
    for name in ("raw", "raw_fast", "udp_multicast"):
        assert record["transports"][name]["pings"] == 200
    assert record["transports"]["raw_fast"]["flood_lost"] == 0  # its FIFO waits, never drops
    assert record["reach"]["fastest_raw"] in ("raw", "raw_fast")
    names = [b["budget"] for b in record["budgets"]]
    assert len(names) == 5 and all(b["met"] is not None for b in record["budgets"])
    lines = bench_zenoh.summary_lines(record)
    assert any("budget RTT p99" in line for line in lines)
    assert any("fastest raw Zenoh" in line for line in lines)
