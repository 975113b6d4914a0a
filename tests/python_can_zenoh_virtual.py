"""The Zenoh bus under python-can's ``virtual`` name (see ``tests/python_can_zenoh_plugin.py``).

Every bus uses the run's private hub port and key prefix (``POWERCTL_PYCAN_PORT``,
``POWERCTL_PYCAN_KEY_PREFIX``), also when a test passes ``ignore_config=True``.
"""

from __future__ import annotations

import os
from typing import Any

from can.typechecking import CanFilters, Channel

from controller.transport.zenoh_bus import ZenohBus


class ZenohAsVirtualBus(ZenohBus):
    """A :class:`ZenohBus` on this run's private port and key prefix."""

    opened = 0  # buses opened in this run

    def __init__(
        self, channel: Channel | None = None, can_filters: CanFilters | None = None, **kwargs: Any
    ) -> None:
        kwargs.setdefault("port", os.environ["POWERCTL_PYCAN_PORT"])
        kwargs.setdefault("key_prefix", os.environ["POWERCTL_PYCAN_KEY_PREFIX"])
        super().__init__(channel, can_filters, **kwargs)
        ZenohAsVirtualBus.opened += 1
