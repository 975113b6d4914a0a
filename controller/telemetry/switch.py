"""The ``--telemetry`` switch of ``powerctl run`` and ``powerctl sim endurance``: turn on the
loopback telemetry publisher for ``powerctl monitor`` without editing the config.

The car configs keep ``[telemetry] enabled = false``; ``--telemetry`` enables it for this run,
keeping the config's other ``[telemetry]`` settings (rate, key, endpoints). With no
``telemetry.connect`` / ``listen`` the publisher joins the loopback auto hub on
``--telemetry-port`` (default 17447, the port ``powerctl monitor`` looks at by default).
Importing this module imports neither Zenoh nor the runtime.
"""

from __future__ import annotations

import argparse
import dataclasses

from controller.config.settings import Settings
from controller.errors import InputError


def add_telemetry_arguments(parser: argparse.ArgumentParser) -> None:
    """``--telemetry`` and ``--telemetry-port``."""
    parser.add_argument("--telemetry", action="store_true",
                        help="publish the controller's state for `powerctl monitor` (Zenoh, "
                             "loopback; turns on the config's [telemetry], off in the car configs)")
    parser.add_argument("--telemetry-port", type=int, default=None, metavar="PORT",
                        help="with --telemetry: loopback auto-hub port (default 17447, as "
                             "`powerctl monitor --port`)")


def telemetry_settings(settings: Settings, enabled: bool,
                       port: int | None) -> tuple[Settings, int | None]:
    """``settings`` with telemetry on when ``enabled`` (else as given), and the hub port."""
    if port is not None and not enabled:
        raise InputError("--telemetry-port needs --telemetry")
    if port is not None and not 1 <= port <= 65535:
        raise InputError(f"--telemetry-port {port}: expected a TCP port 1..65535")
    if not enabled or settings.telemetry.enabled:
        return settings, port
    return dataclasses.replace(
        settings, telemetry=dataclasses.replace(settings.telemetry, enabled=True)), port
