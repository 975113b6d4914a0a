"""``powerctl monitor``: the view, ``--once`` (text and JSON), errors, and a clean Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from cantools.database.can import Database

from controller.config.settings import Settings
from controller.telemetry.capture import StateCapture
from controller.telemetry.schema import encode, state_document
from sim_harness.monitor.view import render
from tests.conftest import REPO
from tests.telemetry_rig import Rig, free_port, telemetry, wait_until

pytestmark = pytest.mark.timeout(120)

POWERCTL = str(Path(sys.executable).with_name("powerctl"))


def _monitor(*args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([POWERCTL, "monitor", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_view_shows_limits_reasons_soc_temperatures_timing_counters(et17_settings: Any,
                                                                   et17_db: Any) -> None:
    rig = Rig(et17_settings, et17_db, transport=None, port=free_port())
    rig.run(300)
    cap = StateCapture(rig.controller, rig.loop.stats, None)
    doc = json.loads(encode(state_document(cap.layout, "et17", 3, 3.0, time.time(),
                                           cap.capture(), rig.publisher.counters())))
    text = "\n".join(render(doc, age_s=0.1, samples=3, rate_hz=10.0))
    out = doc["limits"]
    assert f"{out['discharge_current_a']:7.1f} A" in text and out["discharge_reason"] in text
    assert "SoC " in text and f"{doc['estimates']['battery']['soc'] * 100:.1f} %" in text
    assert "MOTOR RL" in text and "MOTOR RR" in text and "hottest" in text
    assert "overruns 0" in text and "decoded" in text and "TELEMETRY" in text
    assert "status OK" in text


class _Publishing:
    """The controller ticking (paced) on a thread while a monitor process runs."""

    def __init__(self, settings: Settings, db: Database, port: int) -> None:
        self.rig = Rig(settings, db, telemetry=telemetry(settings, rate_hz=20.0), port=port)
        self.stop = threading.Event()

    def __enter__(self) -> Rig:
        self.rig.publisher.start()
        assert wait_until(lambda: self.rig.publisher.opened, 10.0)
        self.thread = self.rig.run_in_background(self.stop, pace_s=0.005)
        return self.rig

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.rig.publisher.stop()


def test_once_prints_one_sample(et17_settings: Any, et17_db: Any) -> None:
    port = free_port()
    with _Publishing(et17_settings, et17_db, port):
        proc = _monitor("--once", "--port", str(port), "--timeout", "20")
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "vehicle et17" in out and "LIMITS" in out and "BATTERY" in out
    assert "\x1b[" not in out  # one plain sample, no escape codes


def test_once_json_prints_the_document(et17_settings: Any, et17_db: Any) -> None:
    port = free_port()
    with _Publishing(et17_settings, et17_db, port):
        proc = _monitor("--once", "--json", "--port", str(port), "--key", "powerctl/et17/state")
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    doc = json.loads(out)
    assert doc["schema"] == "powerctl.telemetry.state" and doc["vehicle"] == "et17"


def test_once_without_a_publisher_times_out_with_one_line() -> None:
    proc = _monitor("--once", "--port", str(free_port()), "--timeout", "1")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and out == ""
    assert "no telemetry sample on powerctl/*/state within 1 s" in err


def test_bad_key_is_an_input_error() -> None:
    proc = _monitor("--once", "--key", "a//b", "--port", str(free_port()))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "--key" in err and "Traceback" not in err


def test_live_view_refreshes_and_exits_cleanly_on_ctrl_c(et17_settings: Any, et17_db: Any) -> None:
    port = free_port()
    with _Publishing(et17_settings, et17_db, port):
        proc = _monitor("--port", str(port), "--refresh-hz", "10")
        assert proc.stdout is not None
        seen: list[str] = []

        def read() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                seen.append(line)

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        assert wait_until(lambda: sum("LIMITS" in line for line in seen) >= 2, 30.0), seen[-5:]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0
        reader.join(5.0)
        assert proc.stderr is not None
        err = proc.stderr.read()
        proc.stdout.close()
        proc.stderr.close()
    assert "Traceback" not in err
