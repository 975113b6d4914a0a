"""Soak runs: long simulated time and real time, checking memory and frame loss.

    python -m sim_harness.soak sim --hours 2 [--json OUT]
    python -m sim_harness.soak realtime --minutes 10 [--json OUT]

``sim``: the SIL rig (a plant with a varying drive current, frames at realistic rates) drives the
controller in simulated time for the given hours; tracemalloc measures the memory held by
allocations made in ``controller/`` at intervals — it must not grow after warm-up.

``realtime``: the controller service on the monotonic clock (the car's loop) with a plant thread
sending the vehicle's frames at 100 Hz on a python-can virtual bus: every frame the plant sent
must be received (no missed frames); overruns, lateness and the process RSS are reported, not
asserted (this VM stalls for tens of milliseconds).
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
import tracemalloc
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from controller.cli_contract import write_text_atomic

if TYPE_CHECKING:
    from sim_harness.frames import FrameFactory

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config" / "et17.toml"


def _rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def _controller_bytes(snapshot: tracemalloc.Snapshot) -> int:
    stats = snapshot.filter_traces([tracemalloc.Filter(True, str(REPO / "controller") + "/*")])
    return sum(s.size for s in stats.statistics("filename"))


def soak_sim(hours: float, sample_every_s: float = 600.0) -> dict[str, Any]:
    """Run the SIL rig for ``hours`` of simulated time; return memory samples and counts."""
    from controller.config.loader import load_settings
    from sim_harness.sil import SilRig

    settings = load_settings(CONFIG)
    rig = SilRig(settings, initial_soc=0.95)
    period = settings.loop.period_s
    n_ticks = round(hours * 3600.0 / period)
    every = round(sample_every_s / period)
    warm = round(60.0 / period)
    samples: list[dict[str, float]] = []
    started = time.perf_counter()
    tracemalloc.start(1)
    baseline = None
    for k in range(n_ticks):
        t = k * period
        # a drive-like current: 20 s pulses up to 120 A with regen, so every path is exercised
        rig.plant.pack_current_a = 60.0 + 60.0 * math.sin(2 * math.pi * t / 20.0)
        rig.plant.motor_phase_peak_a = 2.0 * abs(rig.plant.pack_current_a)
        rig.tick()
        if k == warm:
            baseline = _controller_bytes(tracemalloc.take_snapshot())
        if k > warm and (k - warm) % every == 0:
            samples.append({"sim_time_s": t,
                            "controller_bytes": _controller_bytes(tracemalloc.take_snapshot()),
                            "rss_kib": _rss_kib()})
    tracemalloc.stop()
    wall = time.perf_counter() - started
    c = rig.controller
    growth = samples[-1]["controller_bytes"] - (baseline or 0) if samples else 0
    return {
        "mode": "sim", "sim_hours": hours, "ticks": n_ticks, "wall_s": wall,
        "controller_bytes_after_warmup": baseline, "controller_bytes_growth": growth,
        "samples": samples, "final_soc_pct": 100 * c.battery.soc,
        "frames_decoded": c.signal_map.counters.decoded,
        "frames_rejected": c.signal_map.counters.rejected(),
        "faults_ticks": c.counters.faults,
    }


@dataclass
class _PlantCounts:
    """Frames the plant thread sent, and controller frames it read back."""

    sent: int = 0
    commands: int = 0


def _plant_frames(ff: FrameFactory, t: float, k: int) -> list[can.Message]:
    """Tick ``k`` (at 100 Hz) of the plant: a 20 s current sine (A) with regen; the slow
    frames every 5th / 10th tick."""
    current = 60.0 + 60.0 * math.sin(2 * math.pi * t / 20.0)
    frames = [ff.bms_pack_state(t, current, 560.0 - 0.02 * current, 80.0)]
    if k % 10 == 0:
        frames += [ff.bms_limits(t, 180.0, 45.0, 30.0, 29.0),
                   ff.bms_cell_voltages(t, 3.86, 3.9)]
    for inv in ("RL", "RR"):
        frames += [ff.inverter_speed(t, inv, 30000.0, 560.0),
                   ff.inverter_current(t, inv, abs(current), current / 2)]
        if k % 10 == 0:
            frames.append(ff.inverter_temps(t, inv, 40.0, 35.0))
    if k % 5 == 0:
        frames.append(ff.vehicle_sensors(t, 30.0, 30.0, 20.0, 12.0))
    return frames


def _run_plant(channel: str, ff: FrameFactory, stop: threading.Event,
               counts: _PlantCounts) -> None:
    """The plant thread: send each tick's frames at 100 Hz until ``stop``, reading back what
    the controller sends."""
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    k = 0
    next_t = time.monotonic()
    try:
        while not stop.is_set():
            for f in _plant_frames(ff, time.monotonic(), k):
                bus.send(f)
                counts.sent += 1
            # Read what the controller sent (as the inverters would): an unread virtual
            # bus queue would grow without bound and be mistaken for a leak.
            while bus.recv(timeout=0) is not None:
                counts.commands += 1
            k += 1
            next_t += 0.01
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    finally:
        bus.shutdown()


def _lateness_histogram(lat: list[float]) -> dict[str, int]:
    """Ticks per lateness bin (ms, 0.1 to 100 and above)."""
    hist_edges = [0.1, 0.5, 1, 2, 5, 10, 20, 50, 100, math.inf]
    hist: dict[str, int] = {}
    lo = 0.0
    for edge in hist_edges:
        hist[f"{lo}-{edge} ms"] = sum(1 for x in lat if lo <= x < edge)
        lo = edge
    return hist


def soak_realtime(minutes: float) -> dict[str, Any]:
    """Run the service in real time for ``minutes`` against a plant thread on a virtual bus."""
    from controller.config.loader import load_settings
    from controller.runtime.bus_io import BusIO
    from controller.service import ControllerService
    from sim_harness.frames import FrameFactory

    settings = load_settings(CONFIG)
    channel = f"soak-{time.monotonic_ns()}"
    service = ControllerService(settings, BusIO(lambda: can.Bus(
        interface="virtual", channel=channel, ignore_config=True)))
    stop = threading.Event()
    counts = _PlantCounts()
    thread = threading.Thread(target=_run_plant, args=(channel, FrameFactory(settings), stop,
                                                        counts), daemon=True)
    rss: list[dict[str, float]] = []
    deadline = time.monotonic() + minutes * 60.0

    def should_stop() -> bool:
        now = time.monotonic()
        if not rss or now - rss[-1]["t_s"] >= 60.0:
            rss.append({"t_s": now, "rss_kib": _rss_kib()})
        return now >= deadline

    lateness_ms = array("d")  # 8 bytes a tick: 0.5 MB of the RSS figure per 10 min
    orig = service.loop.body

    def body(t: float) -> None:
        lateness_ms.append(1e3 * (time.monotonic() - t))
        orig(t)

    service.loop.body = body
    thread.start()
    started = time.monotonic()
    try:
        service.loop.run(should_stop)
    finally:
        stop.set()
        thread.join(timeout=5)
        time.sleep(0.1)
        service.bus_io.drain(time.monotonic(), service._on_frame)  # what is still queued
        stats = service.loop.stats
        counters = service.bus_io.counters
        sm = service.controller.signal_map.counters
        service.shutdown()
    lat = sorted(lateness_ms)
    t0 = rss[0]["t_s"] if rss else started
    return {
        "mode": "realtime", "minutes": minutes, "wall_s": time.monotonic() - started,
        "ticks": stats.ticks, "overruns": stats.overruns, "skipped_ticks": stats.skipped_ticks,
        "worst_lateness_ms": 1e3 * stats.worst_lateness_s,
        "lateness_ms": {"median": lat[len(lat) // 2], "p99": lat[int(0.99 * len(lat))],
                        "max": lat[-1]} if lat else None,
        "lateness_histogram": _lateness_histogram(lat),
        "plant_frames_sent": counts.sent, "controller_frames_received": counters.received,
        "controller_frames_sent": counters.sent, "plant_frames_read": counts.commands,
        "missed_frames": counts.sent - counters.received,
        "frames_decoded": sm.decoded, "frames_rejected": sm.rejected(),
        "rss_kib": [{"t_s": round(r["t_s"] - t0, 1), "rss_kib": r["rss_kib"]} for r in rss],
    }


def main() -> None:
    """CLI (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m sim_harness.soak", description=__doc__)
    sub = p.add_subparsers(dest="mode", required=True)
    s = sub.add_parser("sim")
    s.add_argument("--hours", type=float, default=2.0)
    s.add_argument("--json")
    r = sub.add_parser("realtime")
    r.add_argument("--minutes", type=float, default=10.0)
    r.add_argument("--json")
    args = p.parse_args()
    result = soak_sim(args.hours) if args.mode == "sim" else soak_realtime(args.minutes)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        write_text_atomic(args.json, text)


if __name__ == "__main__":
    main()
