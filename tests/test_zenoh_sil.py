"""Plant, controller and logger in three processes over the Zenoh bus: no frame lost.

The plant is python-can's own player replaying a synthetic drive log in real time; the controller
is ``powerctl run --interface zenoh``; the logger is python-can's ``can.logger``. Loopback only.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can

from controller.config.settings import Settings
from sim_harness.synthetic import write_log
from tests.conftest import CONFIG_ET17, REPO


def _read(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


def _wait_for(path: Path, min_bytes: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < min_bytes):
        time.sleep(0.05)


def test_plant_controller_logger_over_zenoh(et17_settings: Settings, tmp_path: Path) -> None:
    channel = f"sil-{os.getpid()}"
    plant_log = tmp_path / "plant.log"
    n_plant = write_log(et17_settings, plant_log, duration_s=3.0, seed=2)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    logger_out = tmp_path / "bus.log"
    record = tmp_path / "controller.log"
    py = sys.executable
    logger = subprocess.Popen([py, "-m", "can.logger", "-i", "zenoh", "-c", channel, "-f",
                               str(logger_out)], cwd=REPO, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    controller = subprocess.Popen([py, "-m", "controller.cli", "run", "--config",
                                   str(CONFIG_ET17), "--interface", "zenoh", "--channel",
                                   channel, "--record", str(record)], cwd=REPO, env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # The controller publishes from its first tick: once the logger has its frames, the
        # bus, the controller and the logger are all up.
        _wait_for(logger_out, 2000, 60)
        player = subprocess.run([py, "-m", "can.player", "-i", "zenoh", "-c", channel,
                                 str(plant_log)], cwd=REPO, env=env, timeout=120,
                                capture_output=True)
        assert player.returncode == 0, player.stderr[-500:]
        time.sleep(1.0)  # let the last frames arrive and a few more ticks run
    finally:
        for proc in (controller, logger):
            proc.send_signal(signal.SIGINT)
        for proc in (controller, logger):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if controller.stderr is not None:
            controller.stderr.close()
    assert controller.returncode == 0
    plant_frames = _read(plant_log)
    assert len(plant_frames) == n_plant
    key = [(f.arbitration_id, bytes(f.data)) for f in plant_frames]
    on_bus = [(f.arbitration_id, bytes(f.data)) for f in _read(logger_out)]
    received = [(f.arbitration_id, bytes(f.data)) for f in _read(record) if f.is_rx]
    # No frame lost: the logger and the controller each got every plant frame, in order.
    wanted = set(key)
    assert [k for k in on_bus if k in wanted] == key
    assert [k for k in received if k in wanted] == key
    # And the controller's own frames reached the logger.
    assert any(k[0] == 0x300 for k in on_bus)
