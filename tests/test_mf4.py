"""ASAM MDF4 (.mf4, python-can's mf4 extra → asammdf): `run --record x.mf4` and `replay --out
x.mf4` write what the project's log reader reads back frame for frame, and `replay` reads an
.mf4 log as it reads the candump log of the same frames."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import can
import pytest

from controller.cli import main
from controller.errors import InputError
from controller.runtime.recorder import FrameRecorder, open_log_writer
from sim_harness.replay.readers import read_log
from sim_harness.sim.command import run_endurance
from tests.conftest import CONFIG_ET17, REPO
from tests.sim_fixtures import SIM_CONFIG

pytest.importorskip("asammdf", reason="the mf4 extra (asammdf) is part of the dev install")

POWERCTL = str(Path(sys.executable).with_name("powerctl"))


def _frames(path: Path) -> list[tuple[float, int, bool, bytes, bool]]:
    return [(m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data), m.is_rx)
            for m in read_log(path) if not (m.is_error_frame or m.is_remote_frame)]


def _same(a: list[tuple[float, int, bool, bytes, bool]],
          b: list[tuple[float, int, bool, bytes, bool]], direction: bool = True) -> None:
    assert len(a) == len(b) > 0
    for x, y in zip(a, b, strict=True):
        assert x[1:4] == y[1:4]
        if direction:
            assert x[4] == y[4]
        assert x[0] == pytest.approx(y[0], abs=1e-6)  # MDF4 stores time as float64 offsets


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mf4_sim")
    run_endurance(CONFIG_ET17, SIM_CONFIG, out, duration_s=4.0, plots=False, progress=False)
    return out / "can.log"


def test_recorder_writes_mf4_as_it_writes_candump(sim_log: Path, tmp_path: Path) -> None:
    msgs = list(read_log(sim_log))[:3000]
    paths = [tmp_path / "rec.log", tmp_path / "rec.mf4"]
    for path in paths:
        rec = FrameRecorder(path, flush_interval_s=0.05)
        for m in msgs:
            rec.record(m, m.is_rx)
        rec.close()
    log, mf4 = (_frames(p) for p in paths)
    _same(log, mf4)
    assert {f[4] for f in mf4} == {True, False}  # received and sent frames both kept


def test_replay_out_mf4_equals_replay_out_log(sim_log: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    outs = [tmp_path / "out.log", tmp_path / "out.mf4"]
    for out in outs:
        assert main(["replay", str(sim_log), "--config", str(CONFIG_ET17), "--out",
                     str(out)]) == 0, capsys.readouterr().err
    _same(_frames(outs[0]), _frames(outs[1]), direction=False)


def test_replay_reads_an_mf4_log_as_the_same_candump_log(sim_log: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    as_mf4 = tmp_path / "in.mf4"
    with can.Logger(str(as_mf4)) as writer:
        for m in read_log(sim_log):
            writer.on_message_received(m)
    _same(_frames(sim_log), _frames(as_mf4))
    outs = {}
    for name, log in (("from_log", sim_log), ("from_mf4", as_mf4)):
        outs[name] = tmp_path / f"{name}.log"
        assert main(["replay", str(log), "--config", str(CONFIG_ET17), "--out",
                     str(outs[name])]) == 0, capsys.readouterr().err
    sent_log, sent_mf4 = _frames(outs["from_log"]), _frames(outs["from_mf4"])
    _same(sent_log, sent_mf4, direction=False)


def test_run_record_mf4_is_read_back_by_replay(tmp_path: Path) -> None:
    rec = tmp_path / "run.mf4"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run([POWERCTL, "run", "--config", str(CONFIG_ET17), "--interface",
                           "virtual", "--channel", f"mf4{os.getpid()}", "--record", str(rec),
                           "--max-ticks", "50"], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    frames = _frames(rec)
    assert len(frames) >= 50 and not any(f[4] for f in frames)  # the controller's own frames
    out = tmp_path / "replayed.log"
    assert main(["replay", str(rec), "--config", str(CONFIG_ET17), "--out", str(out)]) == 0


def test_missing_asammdf_is_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    def no_asammdf(*_a: object, **_k: object) -> None:
        raise ImportError("No module named 'asammdf'")

    monkeypatch.setattr(can, "Logger", no_asammdf)
    with pytest.raises(InputError, match=r"needs the optional asammdf package .*powerctl\[mf4\]"):
        open_log_writer(tmp_path / "x.mf4")
    with pytest.raises(ImportError):
        open_log_writer(tmp_path / "x.blf")  # not an optional format: the error stays as it was
