"""`powerctl monitor` out of the box: `--telemetry` on `run` (virtual CAN interface) and on
`sim endurance` publishes on the loopback hub; without it (the car configs keep telemetry off)
nothing is published."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from controller.config.loader import load_settings
from controller.errors import InputError
from controller.telemetry.switch import telemetry_settings
from tests.conftest import CONFIG_ET17, REPO
from tests.telemetry_rig import free_port

pytestmark = pytest.mark.timeout(180)

POWERCTL = str(Path(sys.executable).with_name("powerctl"))


def _start(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([POWERCTL, *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _monitor_sees(port: int, producer: list[str], timeout_s: float = 60.0) -> tuple[int, str]:
    """Start a one-sample monitor, then the producer; (monitor exit code, its output)."""
    monitor = _start("monitor", "--once", "--port", str(port), "--timeout", str(timeout_s))
    proc = _start(*producer)
    try:
        out, err = monitor.communicate(timeout=timeout_s + 30)
    finally:
        _p_out, p_err = proc.communicate(timeout=120)
    assert proc.returncode == 0, p_err
    return monitor.returncode, out + err


def test_car_config_keeps_telemetry_off_and_the_switch_turns_it_on() -> None:
    settings = load_settings(CONFIG_ET17)
    assert not settings.telemetry.enabled
    on, port = telemetry_settings(settings, True, 17500)
    assert on.telemetry.enabled and port == 17500
    assert on.telemetry.rate_hz == settings.telemetry.rate_hz  # the rest as configured
    off, _ = telemetry_settings(settings, False, None)
    assert off is settings
    with pytest.raises(InputError, match="needs --telemetry"):
        telemetry_settings(settings, False, 17500)
    with pytest.raises(InputError, match="TCP port"):
        telemetry_settings(settings, True, 70000)


def test_monitor_sees_run_telemetry_on_the_virtual_interface() -> None:
    port = free_port()
    code, text = _monitor_sees(port, ["run", "--config", str(CONFIG_ET17), "--interface",
                                      "virtual", "--channel", f"tele{port}", "--telemetry",
                                      "--telemetry-port", str(port), "--max-ticks", "1500"])
    assert code == 0, text
    assert "vehicle et17" in text and "LIMITS" in text


def test_monitor_sees_sim_endurance_telemetry(tmp_path: Path) -> None:
    port = free_port()
    code, text = _monitor_sees(port, ["sim", "endurance", "--out", str(tmp_path / "run"),
                                      "--duration", "300", "--no-plots", "--quiet",
                                      "--telemetry", "--telemetry-port", str(port)])
    assert code == 0, text
    assert "vehicle et17" in text and "BATTERY" in text
    assert (tmp_path / "run" / "summary.json").is_file()


def test_without_the_switch_nothing_is_published() -> None:
    port = free_port()
    code, text = _monitor_sees(port, ["run", "--config", str(CONFIG_ET17), "--interface",
                                      "virtual", "--channel", f"tele{port}", "--max-ticks",
                                      "300"], timeout_s=4.0)
    assert code == 1 and "no telemetry sample" in text, text
