"""Benchmark the ``zenoh`` python-can interface side by side with raw Zenoh and ``udp_multicast``.

Run ``python -m sim_harness.bench_zenoh`` (``--help`` for options; ``powerctl bench`` runs it as
its ``zenoh`` section). For each transport, in one run and two processes on this machine
(loopback, multicast scouting off):

* ``zenoh``: ``can.Bus(interface="zenoh")`` with default options (the echo process holds the
  loopback hub, the driver is its client);
* ``raw``: raw Zenoh put/subscribe of the same 35-byte payload (one wire-format frame), the same
  topology and session settings (a router session in the echo process, a client session in the
  driver), a subscriber callback handing each sample to the thread that reads it, as the
  interface does;
* ``raw_fast``: the fastest raw set-up found: ``raw`` with Zenoh's low-latency transport (QoS
  off) on both ends and the samples read from a FIFO channel by the reading thread itself (no
  Python callback thread); ``raw_lowlatency`` and ``raw_channel`` (only with ``--only``) change
  one of the two each;
* ``udp_multicast``: python-can's own ``udp_multicast`` interface (needs ``msgpack``).

Round trip: the driver sends a frame, the echo process receives it and sends it back, the driver
receives it; ``--pings`` round trips (after 100 warm-up ones), one at a time, ``time.perf_counter``.
Throughput: the driver sends frames back to back for ``--flood-s`` seconds; delivered frames/s =
frames the echo received / (its last arrival - the first send); lost = sent - received.

Prints one line per transport, the budgets with their verdicts, and a JSON line (``--json``: JSON
only).
"""

from __future__ import annotations

import argparse
import json
import queue
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any, Protocol

import can

#: Raw Zenoh variants: (low-latency transport, FIFO channel read by the reader itself).
RAW_VARIANTS = {
    "raw": (False, False),
    "raw_lowlatency": (True, False),
    "raw_channel": (False, True),
    "raw_fast": (True, True),
}
TRANSPORTS = ("raw", "raw_fast", "zenoh", "udp_multicast")
CHOICES = (*RAW_VARIANTS, "zenoh", "udp_multicast")
#: Samples the raw FIFO channel holds (a full one makes Zenoh wait: no loss).
_RAW_CHANNEL_SAMPLES = 16384
PING_ID = 0x100
PONG_ID = 0x101
FLOOD_ID = 0x200
END_ID = 0x7FF
WARMUP_PINGS = 100
_SEQ = struct.Struct("<Q")
_KEY_PING = "powerctl/bench/ping"
_KEY_PONG = "powerctl/bench/pong"
_MCAST_GROUP = "239.74.163.2"
#: Budgets of the zenoh interface (docs/zenoh.md).
RTT_MEDIAN_OVER_RAW_MAX = 2.0
RTT_P99_MAX_US = 2000.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _percentile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile of an ascending list (q in 0..100)."""
    if not sorted_values:
        return float("nan")
    rank = max(0, min(len(sorted_values) - 1, round(q / 100.0 * len(sorted_values)) - 1))
    return sorted_values[rank]


class _Link(Protocol):
    """What the driver and echo roles need from a transport."""

    def send(self, frame_id: int, seq: int) -> None: ...

    def recv(self, timeout_s: float) -> tuple[int, int] | None: ...

    def counters(self) -> dict[str, int]: ...

    def close(self) -> None: ...


class _CanLink:
    """A python-can bus (``zenoh`` or ``udp_multicast``) carrying (frame id, 8-byte sequence)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def send(self, frame_id: int, seq: int) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id, data=_SEQ.pack(seq),
                                  is_extended_id=False))

    def recv(self, timeout_s: float) -> tuple[int, int] | None:
        msg = self.bus.recv(timeout_s)
        if msg is None:
            return None
        seq = _SEQ.unpack(bytes(msg.data))[0] if len(msg.data) == 8 else 0
        return msg.arbitration_id, seq

    def counters(self) -> dict[str, int]:
        return {name: int(getattr(self.bus, name)) for name in
                ("dropped_frames", "lost_frames", "unconfirmed_frames") if hasattr(self.bus, name)}

    def close(self) -> None:
        self.bus.shutdown()


class _RawZenohLink:
    """Raw Zenoh: one publisher, one subscriber, the same payload size. The subscriber is a
    callback handing samples to a queue (zenoh-python runs it on its own thread), or with
    ``channel`` a FIFO channel that the reading thread waits on itself; ``lowlatency`` switches
    both ends to Zenoh's low-latency transport without QoS."""

    def __init__(self, port: int, echo: bool, lowlatency: bool, channel: bool) -> None:
        import zenoh

        from controller.transport.wire import encode_frame
        from controller.transport.zenoh_session import client_config, hub_config

        self._encode = encode_frame
        cfg = hub_config(port) if echo else client_config(port)
        if lowlatency:
            cfg.insert_json5("transport/unicast/lowlatency", "true")
            cfg.insert_json5("transport/unicast/qos/enabled", "false")
        self.session = zenoh.open(cfg)
        out_key, in_key = (_KEY_PONG, _KEY_PING) if echo else (_KEY_PING, _KEY_PONG)
        self.publisher = self.session.declare_publisher(
            out_key, congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)
        self.inbox: queue.SimpleQueue[tuple[int, int]] = queue.SimpleQueue()
        self._channel: Any = None
        self.subscriber: Any
        if channel:
            self.subscriber = self.session.declare_subscriber(
                in_key, zenoh.handlers.FifoChannel(_RAW_CHANNEL_SAMPLES))
            self._channel = self.subscriber.handler
        else:
            self.subscriber = self.session.declare_subscriber(in_key, self._on_sample)
        self._msg = can.Message(arbitration_id=PING_ID, data=bytes(8), is_extended_id=False)

    @staticmethod
    def _unpack(sample: Any) -> tuple[int, int]:
        payload = sample.payload.to_bytes()
        return struct.unpack_from("<I", payload, 2)[0], _SEQ.unpack_from(payload, 27)[0]

    def _on_sample(self, sample: Any) -> None:
        self.inbox.put(self._unpack(sample))

    def send(self, frame_id: int, seq: int) -> None:
        msg = self._msg
        msg.arbitration_id = frame_id
        msg.data = bytearray(_SEQ.pack(seq))
        self.publisher.put(self._encode(msg, time.time(), 1, seq))

    def recv(self, timeout_s: float) -> tuple[int, int] | None:
        if self._channel is not None:
            # A Zenoh channel's recv() has no timeout: it waits (GIL released) until a sample
            # comes; the benchmark's process timeouts end a run whose peer died.
            return self._unpack(self._channel.recv())
        try:
            return self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def counters(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        self.subscriber.undeclare()
        self.publisher.undeclare()
        self.session.close()


def _open(transport: str, port: int, echo: bool) -> _Link:
    if transport in RAW_VARIANTS:
        lowlatency, channel = RAW_VARIANTS[transport]
        return _RawZenohLink(port, echo, lowlatency, channel)
    if transport == "zenoh":
        return _CanLink(can.Bus(interface="zenoh", channel="bench", port=port,
                                ignore_config=True))
    return _CanLink(can.Bus(interface="udp_multicast", channel=_MCAST_GROUP, port=port,
                            hop_limit=0, ignore_config=True))


def run_echo(transport: str, port: int, timeout_s: float) -> dict[str, Any]:
    """Answer pings with pongs; count flood frames until the end marker."""
    link = _open(transport, port, echo=True)
    print("ready", flush=True)
    flood = 0
    first_ns = last_ns = 0
    flood_sent = -1
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            got = link.recv(0.5)
            if got is None:
                continue
            frame_id, seq = got
            if frame_id == PING_ID:
                link.send(PONG_ID, seq)
            elif frame_id == FLOOD_ID:
                now = time.monotonic_ns()
                if flood == 0:
                    first_ns = now
                flood += 1
                last_ns = now
            elif frame_id == END_ID:
                flood_sent = seq
                break
        return {"flood_received": flood, "flood_sent": flood_sent, "flood_first_ns": first_ns,
                "flood_last_ns": last_ns, **link.counters()}
    finally:
        link.close()


def run_driver(transport: str, port: int, pings: int, flood_s: float) -> dict[str, Any]:
    """Ping-pong ``pings`` times (after a warm-up), then flood for ``flood_s`` seconds."""
    link = _open(transport, port, echo=False)
    try:
        rtts_us: list[float] = []
        timeouts = 0
        seq = 0
        # Warm-up doubles as the route check: udp_multicast and raw Zenoh have no open handshake.
        while len(rtts_us) < WARMUP_PINGS + pings:
            seq += 1
            t0 = time.perf_counter()
            link.send(PING_ID, seq)
            while True:
                got = link.recv(0.5)
                if got is None:
                    timeouts += 1
                    break
                if got == (PONG_ID, seq):
                    rtts_us.append((time.perf_counter() - t0) * 1e6)
                    break
            if timeouts > 50 + pings // 10:
                raise RuntimeError(f"{transport}: {timeouts} pings unanswered")
            time.sleep(0.0005)
        rtts = sorted(rtts_us[WARMUP_PINGS:])
        time.sleep(0.2)
        sent = 0
        start_ns = time.monotonic_ns()
        stop_ns = start_ns + int(flood_s * 1e9)
        while time.monotonic_ns() < stop_ns:
            for _ in range(100):
                link.send(FLOOD_ID, sent)
                sent += 1
        send_s = (time.monotonic_ns() - start_ns) / 1e9
        time.sleep(0.5)
        link.send(END_ID, sent)
        return {"rtt_median_us": _percentile(rtts, 50), "rtt_p99_us": _percentile(rtts, 99),
                "rtt_max_us": rtts[-1] if rtts else float("nan"), "pings": len(rtts),
                "ping_timeouts": timeouts, "flood_start_ns": start_ns, "flood_sent": sent,
                "flood_send_s": send_s, **link.counters()}
    finally:
        link.close()


def _spawn(role: str, transport: str, port: int, args: argparse.Namespace) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "sim_harness.bench_zenoh", "--role", role, "--only", transport,
           "--port", str(port), "--pings", str(args.pings), "--flood-s", str(args.flood_s)]
    if args.switch_interval_s:
        cmd += ["--switch-interval-s", str(args.switch_interval_s)]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _last_json(text: str, what: str) -> dict[str, Any]:
    for line in reversed(text.splitlines()):
        if line.startswith("{"):
            return dict(json.loads(line))
    raise RuntimeError(f"{what}: no result in its output: {text[-500:]!r}")


def _measure(transport: str, args: argparse.Namespace) -> dict[str, Any]:
    """Echo and driver processes for one transport; their figures merged."""
    port = _free_port()
    echo = _spawn("echo", transport, port, args)
    try:
        assert echo.stdout is not None
        line = echo.stdout.readline()
        if not line.startswith("ready"):
            raise RuntimeError(f"{transport} echo did not start: {echo.communicate()[1][-800:]}")
        driver = _spawn("driver", transport, port, args)
        budget_s = 60.0 + args.flood_s * 3 + args.pings * 0.05
        d_out, d_err = driver.communicate(timeout=budget_s)
        if driver.returncode:
            raise RuntimeError(f"{transport} driver failed: {d_err.strip()[-800:]}")
        e_out, e_err = echo.communicate(timeout=budget_s)
        if echo.returncode:
            raise RuntimeError(f"{transport} echo failed: {e_err.strip()[-800:]}")
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.wait()
    d = _last_json(d_out, f"{transport} driver")
    e = _last_json(line + e_out, f"{transport} echo")
    span_s = max(1e-9, (e["flood_last_ns"] - d["flood_start_ns"]) / 1e9)
    return {
        "rtt_median_us": round(d["rtt_median_us"], 1), "rtt_p99_us": round(d["rtt_p99_us"], 1),
        "rtt_max_us": round(d["rtt_max_us"], 1), "pings": d["pings"],
        "ping_timeouts": d["ping_timeouts"],
        "flood_sent": d["flood_sent"], "flood_received": e["flood_received"],
        "flood_lost": d["flood_sent"] - e["flood_received"],
        "delivered_frames_per_s": round(e["flood_received"] / span_s),
        "sender_frames_per_s": round(d["flood_sent"] / max(d["flood_send_s"], 1e-9)),
        "receiver_counters": {k: v for k, v in e.items() if not k.startswith("flood")},
    }


def _median_us(fn: Callable[[], object], n: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean time of ``n`` calls of ``fn`` (µs per call)."""
    means = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        means.append((time.perf_counter() - t0) / n * 1e6)
    return sorted(means)[len(means) // 2]


def _handover_us(n: int = 2000) -> tuple[float, float]:
    """One-way thread hand-over, median µs: SimpleQueue (the transmit thread) and Condition
    (a reader waiting in ``recv``), each as half of a two-thread ping-pong."""
    import threading

    def pingpong(make: Callable[[], tuple[Callable[[], None], Callable[[], None]]]) -> float:
        send_a, wait_a = make()
        send_b, wait_b = make()

        def echo() -> None:
            for _ in range(n):
                wait_a()
                send_b()

        thread = threading.Thread(target=echo, daemon=True)
        thread.start()
        rtts = []
        for _ in range(n):
            t0 = time.perf_counter()
            send_a()
            wait_b()
            rtts.append(time.perf_counter() - t0)
        thread.join()
        return sorted(rtts)[n // 2] / 2 * 1e6

    def simple_queue() -> tuple[Callable[[], None], Callable[[], None]]:
        q: queue.SimpleQueue[int] = queue.SimpleQueue()
        def get() -> None:
            q.get()

        return (lambda: q.put(1)), get

    def condition() -> tuple[Callable[[], None], Callable[[], None]]:
        cond = threading.Condition()
        box: list[int] = []

        def put() -> None:
            with cond:
                box.append(1)
                cond.notify()

        def get() -> None:
            with cond:
                cond.wait_for(lambda: bool(box))
                box.pop()

        return put, get

    return pingpong(simple_queue), pingpong(condition)


def costs() -> dict[str, float]:
    """Per-frame CPU costs inside one process of the interface's Python layer (µs)."""
    from controller.transport.wire import decode_frame, encode_frame

    msg = can.Message(arbitration_id=PING_ID, data=bytes(8), is_extended_id=False)
    payload = encode_frame(msg, time.time(), 1, 1)
    queue_us, condition_us = _handover_us()
    return {
        "encode_frame_us": round(_median_us(lambda: encode_frame(msg, 0.0, 1, 1), 20000), 2),
        "decode_frame_us": round(_median_us(lambda: decode_frame(payload, "bench"), 20000), 2),
        "can_message_us": round(_median_us(lambda: can.Message(
            arbitration_id=1, data=payload[27:], check=False), 20000), 2),
        "handover_simplequeue_us": round(queue_us, 1),
        "handover_condition_us": round(condition_us, 1),
    }


def budgets(results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The zenoh interface's budgets against the other two transports, with verdicts."""
    z, raw, udp = results.get("zenoh"), results.get("raw"), results.get("udp_multicast")
    checks: list[dict[str, Any]] = []

    def check(name: str, value: float | None, limit: float | None, ok: Callable[[], bool]) -> None:
        verdict = None if value is None or limit is None else bool(ok())
        checks.append({"budget": name, "value": value, "limit": limit, "met": verdict})

    zm = z["rtt_median_us"] if z else None
    lim_raw = RTT_MEDIAN_OVER_RAW_MAX * raw["rtt_median_us"] if raw else None
    check("RTT median <= 2 x raw Zenoh (us)", zm, lim_raw, lambda: zm <= lim_raw)  # type: ignore[operator]
    lim_udp = udp["rtt_median_us"] if udp else None
    check("RTT median <= udp_multicast (us)", zm, lim_udp, lambda: zm <= lim_udp)  # type: ignore[operator]
    zp = z["rtt_p99_us"] if z else None
    check("RTT p99 <= 2 ms (us)", zp, RTT_P99_MAX_US, lambda: zp <= RTT_P99_MAX_US)  # type: ignore[operator]
    zt = z["delivered_frames_per_s"] if z else None
    lim_t = udp["delivered_frames_per_s"] if udp else None
    check("delivered frames/s >= udp_multicast", zt, lim_t, lambda: zt >= lim_t)  # type: ignore[operator]
    zl = z["flood_lost"] if z else None
    check("frames lost in the flood = 0", zl, 0, lambda: zl == 0)
    return checks


def compare(pings: int = 1000, flood_s: float = 10.0,
            transports: tuple[str, ...] = TRANSPORTS,
            switch_interval_s: float | None = None) -> dict[str, Any]:
    """Measure every transport in turn; the record with budgets (``powerctl bench`` section)."""
    args = argparse.Namespace(pings=pings, flood_s=flood_s, switch_interval_s=switch_interval_s)
    results: dict[str, dict[str, Any]] = {}
    errors: dict[str, str] = {}
    for transport in transports:
        try:
            results[transport] = _measure(transport, args)
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            errors[transport] = str(exc).splitlines()[-1] if str(exc) else type(exc).__name__
    return {"pings": pings, "flood_s": flood_s, "switch_interval_s": switch_interval_s or
            sys.getswitchinterval(), "transports": results, "errors": errors,
            "budgets": budgets(results), "reach": reach(results), "costs": costs()}


def reach(results: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """Whether any layer on raw Zenoh could meet the median budget against ``udp_multicast`` in
    this run: the fastest raw variant measured against it (None without both)."""
    udp = results.get("udp_multicast")
    raws = {name: r for name, r in results.items() if name in RAW_VARIANTS}
    if udp is None or not raws:
        return None
    name = min(raws, key=lambda n: float(raws[n]["rtt_median_us"]))
    fastest = float(raws[name]["rtt_median_us"])
    return {"fastest_raw": name, "fastest_raw_rtt_median_us": fastest,
            "udp_multicast_rtt_median_us": udp["rtt_median_us"],
            "raw_within_udp_median": fastest <= udp["rtt_median_us"]}


def summary_lines(record: dict[str, Any]) -> list[str]:
    """Human-readable lines: one per transport, then each budget."""
    lines = [f"round trip over {record['pings']} ping-pongs, flood {record['flood_s']:g} s, "
             "two processes, loopback"]
    for name, r in record["transports"].items():
        lines.append(
            f"  {name:14s} RTT median {r['rtt_median_us']:7.0f} us  p99 {r['rtt_p99_us']:7.0f} us"
            f"  max {r['rtt_max_us']:7.0f} us | delivered {r['delivered_frames_per_s']:6d} frames/s"
            f"  (sent {r['flood_sent']}, lost {r['flood_lost']}"
            + "".join(f", {k} {v}" for k, v in r["receiver_counters"].items()) + ")")
    for name, err in record["errors"].items():
        lines.append(f"  {name:14s} not measured: {err}")
    c = record.get("costs")
    if c:
        lines.append(
            f"  per frame, one process: encode {c['encode_frame_us']:.1f} us, decode (incl."
            f" can.Message {c['can_message_us']:.1f} us) {c['decode_frame_us']:.1f} us; thread"
            f" hand-over one way: SimpleQueue {c['handover_simplequeue_us']:.0f} us, Condition"
            f" {c['handover_condition_us']:.0f} us")
    r = record.get("reach")
    if r:
        verdict = ("at or below it" if r["raw_within_udp_median"] else
                   "above it: no layer on raw Zenoh can meet that budget in this run")
        lines.append(
            f"  fastest raw Zenoh ({r['fastest_raw']}) RTT median "
            f"{r['fastest_raw_rtt_median_us']:.0f} us vs udp_multicast "
            f"{r['udp_multicast_rtt_median_us']:.0f} us: {verdict}")
    for b in record["budgets"]:
        verdict = {True: "met", False: "MISSED", None: "n/a"}[b["met"]]
        value = "-" if b["value"] is None else f"{b['value']:g}"
        limit = "-" if b["limit"] is None else f"{b['limit']:g}"
        lines.append(f"  budget {b['budget']}: {value} vs {limit}: {verdict}")
    return lines


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--pings", type=int, default=1000, help="measured round trips")
    parser.add_argument("--flood-s", type=float, default=10.0, help="back-to-back flood length")
    parser.add_argument("--only", action="append", choices=CHOICES,
                        help="measure only this transport (repeatable)")
    parser.add_argument("--switch-interval-s", type=float, default=None,
                        help="sys.setswitchinterval in both processes (default: Python's 0.005)")
    parser.add_argument("--json", action="store_true", help="print only the JSON record")
    parser.add_argument("--role", choices=("echo", "driver"), help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.pings < 1 or args.flood_s <= 0:
        parser.error("--pings and --flood-s must be positive")
    if args.switch_interval_s is not None and args.switch_interval_s <= 0:
        parser.error(f"--switch-interval-s {args.switch_interval_s:g}: expected seconds > 0")
    if args.switch_interval_s:
        sys.setswitchinterval(args.switch_interval_s)
    if args.role is not None:
        transport = (args.only or ["zenoh"])[0]
        if args.role == "echo":
            out = run_echo(transport, args.port, timeout_s=120.0 + args.pings * 0.05 + args.flood_s)
        else:
            out = run_driver(transport, args.port, args.pings, args.flood_s)
        print(json.dumps(out), flush=True)
        return 0
    record = compare(args.pings, args.flood_s, tuple(args.only or TRANSPORTS),
                     args.switch_interval_s)
    if not args.json:
        for line in summary_lines(record):
            print(line)
    print(json.dumps(record))
    return 0


if __name__ == "__main__":
    sys.exit(main())
