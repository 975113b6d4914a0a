"""``powerctl monitor``: subscribe to the controller's telemetry and show it live in the terminal.

Refreshes in place with plain ANSI escape codes (no curses); ``--once`` prints one sample and
exits; Ctrl-C exits cleanly. Connects like the Zenoh CAN bus: by default through the loopback auto
hub (``tcp/127.0.0.1:17447``, start order free), or to ``--connect`` endpoints, with a Zenoh
config file for TLS (``--zenoh-config``). See ``docs/telemetry.md``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any, TextIO

from controller.cli_contract import InputFile, options_given, positive_float, positive_int
from controller.commands import Command

#: Age [s] after which the view says the data is stale.
STALE_AFTER_S = 2.0

_HOME, _CLEAR_EOL, _CLEAR_EOS = "\x1b[H", "\x1b[K", "\x1b[J"
_CLEAR_SCREEN, _HIDE_CURSOR, _SHOW_CURSOR = "\x1b[2J", "\x1b[?25l", "\x1b[?25h"


class _Latest:
    """The newest sample from Zenoh's thread (one reference swap per sample: no lock needed)."""

    def __init__(self) -> None:
        self.sample: tuple[bytes, float] | None = None
        self.count = 0
        self.arrived = threading.Event()

    def on_sample(self, sample: Any) -> None:
        self.sample = (sample.payload.to_bytes(), time.monotonic())
        self.count += 1
        self.arrived.set()


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=InputFile(".toml", what="vehicle config"),
                   help="vehicle config (TOML): key and endpoints from [telemetry]")
    p.add_argument("--key", help="state key expression (default <key_prefix>/<vehicle>/state "
                                 "from --config, else powerctl/*/state: every vehicle)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:17447 or "
                        "tls/127.0.0.1:17449 (repeatable; default: the loopback auto hub)")
    p.add_argument("--port", type=positive_int, default=None,
                   help="loopback auto-hub port (default 17447, as the Zenoh CAN bus)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   type=InputFile(".json5", ".json", what="Zenoh config"),
                   help="Zenoh JSON5 config (TLS certificates for a secured vehicle)")
    p.add_argument("--once", action="store_true", help="print one sample and exit")
    p.add_argument("--json", action="store_true", help="with --once: print the raw JSON document")
    p.add_argument("--timeout", type=positive_float, default=None,
                   help="with --once: seconds to wait for a sample (default 10)")
    p.add_argument("--refresh-hz", type=positive_float, default=None,
                   help="live view refresh rate (default 4)")


def _key_and_endpoints(args: argparse.Namespace) -> tuple[str, list[str]]:
    from controller.errors import InputError

    key = args.key
    connect = list(args.connect or [])
    if args.config:
        from controller.config.loader import load_settings

        settings = load_settings(args.config)
        key = key or f"{settings.telemetry.key_prefix}/{settings.vehicle.name}/state"
        connect = connect or list(settings.telemetry.connect) + list(settings.telemetry.listen)
    key = key or "powerctl/*/state"
    if args.once:
        if args.refresh_hz is not None:
            raise InputError("--refresh-hz is the live view's rate: leave it out with --once")
        args.timeout = 10.0 if args.timeout is None else args.timeout
    else:
        wrong = options_given(args, "json", "timeout")
        if wrong:
            raise InputError(f"{', '.join(wrong)}: only with --once")
        args.refresh_hz = 4.0 if args.refresh_hz is None else args.refresh_hz
    try:
        import zenoh

        zenoh.KeyExpr(key)
    except Exception:
        raise InputError(f"--key: {key!r} is not a Zenoh key expression "
                         "(e.g. powerctl/et17/state)") from None
    return key, connect


def _open_link(args: argparse.Namespace, connect: list[str]) -> Any:
    import can

    from controller.errors import InputError
    from controller.transport.zenoh_session import DEFAULT_PORT, ZenohLink, ZenohOptions

    options = ZenohOptions.from_kwargs(
        port=args.port if args.port is not None else DEFAULT_PORT,
        connect=[c for c in connect if not c.startswith(("tcp/0.0.0.0", "tcp/[::]"))] or None,
        zenoh_config=args.zenoh_config, open_timeout_s=5.0)
    try:
        return ZenohLink(options, name="powerctl-monitor")
    except can.CanInitializationError as exc:
        raise InputError(f"monitor: cannot open the Zenoh session: {exc}") from None


def _decode(payload: bytes) -> dict[str, Any] | str:
    from controller.telemetry.schema import decode

    try:
        return decode(payload)
    except ValueError as exc:
        return str(exc)


def _once(latest: _Latest, args: argparse.Namespace, key: str, out: TextIO) -> int:
    from controller.telemetry.schema import encode
    from sim_harness.monitor.view import render

    deadline = time.monotonic() + args.timeout
    while time.monotonic() < deadline:
        latest.arrived.wait(max(0.0, deadline - time.monotonic()))
        got = latest.sample
        if got is None:
            continue
        doc = _decode(got[0])
        if isinstance(doc, str):
            latest.arrived.clear()
            continue
        if args.json:
            out.write(encode(doc).decode() + "\n")
        else:
            out.write("\n".join(render(doc, samples=latest.count)) + "\n")
        out.flush()
        return 0
    print(f"powerctl monitor: no telemetry sample on {key} within {args.timeout:g} s",
          file=sys.stderr)
    return 1


def _live(latest: _Latest, args: argparse.Namespace, key: str, out: TextIO) -> int:
    from sim_harness.monitor.view import render

    tty = out.isatty()
    period_s = 1.0 / args.refresh_hz
    doc: dict[str, Any] | None = None
    problem = ""
    rate_hz = 0.0
    last_count, last_rate_t = 0, time.monotonic()
    if tty:
        out.write(_HIDE_CURSOR + _CLEAR_SCREEN)
    try:
        while True:
            now = time.monotonic()
            got = latest.sample
            age_s = None
            if got is not None:
                age_s = now - got[1]
                decoded = _decode(got[0])
                if isinstance(decoded, str):
                    problem = f"last sample ignored: {decoded}"
                else:
                    doc, problem = decoded, ""
            if now - last_rate_t >= 1.0:
                rate_hz = (latest.count - last_count) / (now - last_rate_t)
                last_count, last_rate_t = latest.count, now
            if doc is None:
                lines = [f"powerctl monitor: waiting for telemetry on {key} …"]
            else:
                lines = render(doc, age_s=age_s, samples=latest.count, rate_hz=rate_hz)
                if age_s is not None and age_s > STALE_AFTER_S:
                    lines.insert(1, f"!! no new sample for {age_s:.1f} s")
            if problem:
                lines.append(problem)
            lines.append("Ctrl-C to quit")
            if tty:
                out.write(_HOME + "".join(line + _CLEAR_EOL + "\n" for line in lines) + _CLEAR_EOS)
            else:
                out.write("\n".join(lines) + "\n\n")
            out.flush()
            time.sleep(period_s)
    except KeyboardInterrupt:
        return 0
    finally:
        if tty:
            out.write(_SHOW_CURSOR)
            out.flush()


def _run(args: argparse.Namespace) -> int:
    key, connect = _key_and_endpoints(args)
    link = _open_link(args, connect)
    latest = _Latest()
    try:
        import zenoh

        sub = link.session.declare_subscriber(
            key, zenoh.handlers.Callback(latest.on_sample, indirect=False))
        try:
            if args.once:
                return _once(latest, args, key, sys.stdout)
            return _live(latest, args, key, sys.stdout)
        finally:
            sub.undeclare()
    except KeyboardInterrupt:
        return 0
    finally:
        link.close()


COMMAND = Command(
    help="live terminal view of the controller's Zenoh telemetry",
    description=(
        "Subscribe to <key_prefix>/<vehicle>/state and show limits, reasons, SoC, temperatures, "
        "loop timing and counters, refreshed in place. --once prints one sample and exits."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
