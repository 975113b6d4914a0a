"""Fixtures of the zenoh bus tests, loaded with ``pytest_plugins = ("tests.zenoh_fixtures",)``."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from tests.zenoh_rig import free_port


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def buses() -> Iterator[list[can.BusABC]]:
    """Buses opened by a test, shut down afterwards whatever happens."""
    opened: list[can.BusABC] = []
    yield opened
    for bus in opened:
        bus.shutdown()
