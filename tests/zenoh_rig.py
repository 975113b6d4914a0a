"""Shared helpers of the zenoh bus tests (their fixtures: ``tests/zenoh_fixtures.py``)."""

from __future__ import annotations

import socket
from typing import Any

import can

from controller.transport.zenoh_bus import ZenohBus


def free_port() -> int:
    """A loopback TCP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def open_bus(opened: list[can.BusABC], **kwargs: Any) -> ZenohBus:
    """``can.Bus(interface="zenoh", ignore_config=True, **kwargs)``, remembered in ``opened``."""
    bus = can.Bus(interface="zenoh", ignore_config=True, **kwargs)
    assert isinstance(bus, ZenohBus)
    opened.append(bus)
    return bus
