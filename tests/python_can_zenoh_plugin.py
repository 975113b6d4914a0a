"""pytest plugin for python-can's own tests: its ``virtual`` backend name opens a Zenoh bus.

Loaded by ``tests/python_can_suite.py`` (``-p tests.python_can_zenoh_plugin``) for that run only;
the bus class is :class:`tests.python_can_zenoh_virtual.ZenohAsVirtualBus`. The plugin leaves
importing python-can to the test modules (collection), as in python-can's own runs: ``can.Printer``
binds ``sys.stdout`` at import and closes it on ``stop()`` if it is not the current one, so an
earlier import would close pytest's own output.
"""

from __future__ import annotations

from typing import Any


def pytest_collection_modifyitems(session: Any, config: Any, items: list[Any]) -> None:
    """Map ``interface="virtual"`` to the Zenoh bus for this test run (before any test runs)."""
    import can.interfaces

    can.interfaces.BACKENDS["virtual"] = ("tests.python_can_zenoh_virtual", "ZenohAsVirtualBus")


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """How many Zenoh buses the run opened under the ``virtual`` name (proof the mapping held)."""
    from tests.python_can_zenoh_virtual import ZenohAsVirtualBus

    terminalreporter.write_line(f"zenoh buses opened as 'virtual': {ZenohAsVirtualBus.opened}")


def pytest_report_header(config: Any) -> str:
    return "python-can's 'virtual' interface is mapped to the powerctl zenoh bus"
