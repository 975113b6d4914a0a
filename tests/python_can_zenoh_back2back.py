"""python-can's back-to-back test classes, unedited, with both buses on the ``zenoh`` interface.

Collected only by ``tests/python_can_suite.py`` (it imports python-can's ``test`` package from the
downloaded source distribution); the hub port and key prefix come from ``CAN_CONFIG``.
"""

from __future__ import annotations

import uuid

from test import back2back_test  # python-can's test package (source distribution)

_CHANNEL = f"b2b-{uuid.uuid4().hex[:8]}"


class ZenohBack2BackTestCase(back2back_test.Back2BackTestCase):
    INTERFACE_1 = "zenoh"
    CHANNEL_1 = _CHANNEL
    INTERFACE_2 = "zenoh"
    CHANNEL_2 = _CHANNEL


class ZenohThreadSafeBusTestCase(back2back_test.TestThreadSafeBus):
    INTERFACE_1 = "zenoh"
    CHANNEL_1 = _CHANNEL
    INTERFACE_2 = "zenoh"
    CHANNEL_2 = _CHANNEL
