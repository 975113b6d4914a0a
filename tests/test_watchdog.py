"""systemd notify: READY once, WATCHDOG only while the loop meets its deadlines."""

from __future__ import annotations

import socket
from pathlib import Path

import can

from controller.config.settings import Settings
from controller.runtime.bus_io import BusIO
from controller.runtime.clock import SimulatedClock
from controller.runtime.watchdog import SystemdNotifier
from controller.service import ControllerService, deadlines_met


def test_deadlines_met_rule() -> None:
    assert deadlines_met(100, 0) and deadlines_met(100, 5) and deadlines_met(10, 1)
    assert not deadlines_met(100, 6)
    assert not deadlines_met(0, 0)  # a loop that did not run is not alive


def _received(sock: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(256).decode())
        except BlockingIOError:
            return out


def test_service_pets_only_while_on_time(et17_settings: Settings, tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)
    notifier = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"})
    assert notifier.enabled and notifier.watchdog_interval_s == 0.5
    clock = SimulatedClock(0.0)
    service = ControllerService(et17_settings, BusIO(lambda: can.Bus(
        interface="virtual", channel=f"wd-{id(tmp_path)}", ignore_config=True)), clock,
        notifier=notifier)
    try:
        notifier.notify("READY=1")
        for _ in range(300):  # 3 s on time: pets every 0.5 s
            service.loop.run_once()
        on_time = _received(sock)
        assert on_time[0] == "READY=1"
        assert 4 <= on_time.count("WATCHDOG=1") <= 7
        # Now every tick overruns by 15 ms: the loop is late on every tick, no more pets.
        orig = service.loop.body

        def late(t: float) -> None:
            orig(t)
            clock.advance(0.015)

        service.loop.body = late
        for _ in range(150):
            service.loop.run_once()
        late_msgs = _received(sock)
        assert late_msgs.count("WATCHDOG=1") <= 1  # at most the interval that straddles
    finally:
        service.shutdown()
        sock.close()
