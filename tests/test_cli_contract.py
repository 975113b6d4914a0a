"""The command-line contract's mechanism (controller/cli_contract.py, controller/cli.py): path
types, atomic result files, the static command table, and Ctrl-C as a user presses it (SIGINT to
the whole process group) on `run`, `sim endurance`, `validate battery --jobs 2` and `replay`."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from controller import cli
from controller.cli_contract import (
    InputDir,
    InputFile,
    OneLineParser,
    OutputDir,
    OutputFile,
    atomic_output,
    atomic_path,
    one_line,
    write_text_atomic,
)
from controller.commands import Command
from tests.can_helpers import decode_signals
from tests.cli_fixtures import CONFIG_ET17, GOLDEN_LOG, REPO, build_cell

pytestmark = pytest.mark.timeout(300)


# --- path types -------------------------------------------------------------------------------


def _refusal(kind: object, value: str) -> str:
    with pytest.raises(argparse.ArgumentTypeError) as info:
        kind(value)  # type: ignore[operator]
    return str(info.value)


def test_input_file_kinds(tmp_path: Path) -> None:
    ok = tmp_path / "a.csv"
    ok.write_text("x\n")
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "d.csv").mkdir()
    t = InputFile(".csv", what="cell record")
    assert t(str(ok)) == str(ok)  # checked, returned unchanged
    assert "file not found (expected a cell record)" in _refusal(t, str(tmp_path / "no.csv"))
    assert "is a directory" in _refusal(t, str(tmp_path / "d.csv"))
    assert "empty (0 bytes)" in _refusal(t, str(tmp_path / "empty.csv"))
    (tmp_path / "a.txt").write_text("x\n")
    assert "ending in .csv" in _refusal(t, str(tmp_path / "a.txt"))
    assert "expected a directory" in _refusal(InputDir(), str(ok))


def test_output_kinds(tmp_path: Path) -> None:
    out = OutputFile(".json")
    assert out(str(tmp_path / "r.json")) == str(tmp_path / "r.json")
    assert "is a directory" in _refusal(out, str(tmp_path))
    assert "does not exist" in _refusal(out, str(tmp_path / "no" / "r.json"))
    assert "ending in .json" in _refusal(out, str(tmp_path / "r.txt"))
    (tmp_path / "f").write_text("x")
    assert "is a file" in _refusal(OutputDir(), str(tmp_path / "f"))
    assert "cannot create a folder" in _refusal(OutputDir(), str(tmp_path / "f" / "sub"))
    assert OutputDir()(str(tmp_path / "new" / "deeper")) == str(tmp_path / "new" / "deeper")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert "not writable" in _refusal(out, str(ro / "r.json"))


def test_one_line_escapes_what_a_terminal_would_obey() -> None:
    line = one_line("bad \x00\x1b[2J\ufffd\nsecond line")
    assert line == "bad \\x00\\x1b[2J?" and line.isprintable()


# --- atomic results ---------------------------------------------------------------------------


def test_usage_errors_start_with_the_program_name(capsys: pytest.CaptureFixture[str]) -> None:
    """powerctl's subcommands keep "powerctl: error:"; a stand-alone tool names itself."""
    top = OneLineParser(prog="powerctl")
    top.add_subparsers().add_parser("fit").add_argument("--out", required=True)
    tool = OneLineParser(prog="python -m tool", program="python -m tool")
    for parser, argv, expected in (
            (top, ["fit"], "powerctl: error: the following arguments are required: --out"
                           " (see powerctl fit --help)"),
            (tool, ["--all"], "python -m tool: error: unrecognized arguments: --all"
                              " (see python -m tool --help)")):
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args(argv)
        assert exit_.value.code == 2
        assert capsys.readouterr().err == expected + "\n"


def test_atomic_output_replaces_only_a_complete_file(tmp_path: Path) -> None:
    target = tmp_path / "result.json"
    target.write_text("old\n")
    for interruption in (ValueError("disk full"), KeyboardInterrupt()):
        with pytest.raises(type(interruption)), atomic_output(target) as f:
            f.write("half of the ")
            raise interruption
        assert target.read_text() == "old\n"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    write_text_atomic(target, "new\n")
    assert target.read_text() == "new\n"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask


def test_atomic_path_keeps_the_suffix_for_format_by_suffix_writers(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "plot.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"png")
    assert (tmp_path / "plot.png").read_bytes() == b"png"
    with pytest.raises(RuntimeError), atomic_path(tmp_path / "other.png") as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


# --- the command table ------------------------------------------------------------------------

PLUGIN = Command(help="a third-party command", add_arguments=lambda p: None, run=lambda a: 0)


def test_built_in_commands_need_no_installed_metadata(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli, "entry_points", lambda group: [])
    parser = cli.build_parser(["--help"])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert {path[0] for path in cli.BUILTIN_COMMANDS} <= set(sub.choices)


def test_plug_ins_join_and_built_ins_win(monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    plugs = [SimpleNamespace(name="fit.mycell", value="tests.test_cli_contract:PLUGIN"),
             SimpleNamespace(name="run", value="tests.test_cli_contract:PLUGIN")]
    monkeypatch.setattr(cli, "entry_points", lambda group: plugs)
    table = cli.command_table()
    assert table[("fit", "mycell")] == "tests.test_cli_contract:PLUGIN"
    assert table[("run",)] == "controller.service:COMMAND"
    assert cli.main(["fit", "mycell"]) == 0


def test_checkout_help_without_installing() -> None:
    """``python -m controller.cli --help`` from the repository lists every built-in command."""
    res = subprocess.run([sys.executable, "-m", "controller.cli", "--help"], cwd=REPO,
                         capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    for path in cli.BUILTIN_COMMANDS:
        assert path[0] in res.stdout


# --- Ctrl-C -----------------------------------------------------------------------------------


def _start(args: list[str], cwd: Path) -> subprocess.Popen[str]:
    # a session of its own: SIGINT goes to its whole process group, as a terminal's Ctrl-C does
    return subprocess.Popen([sys.executable, "-m", "controller.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})


def _wait_for(predicate: object, proc: subprocess.Popen[str], limit_s: float = 120.0) -> None:
    deadline = time.monotonic() + limit_s
    while not predicate():  # type: ignore[operator]
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the command never got going"
        time.sleep(0.05)


def _interrupt(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, out, err


def _size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


def test_ctrl_c_on_run_sends_the_fault_frame_and_exits_0(tmp_path: Path) -> None:
    import can

    from controller.config.loader import load_settings
    from controller.runtime.dbc import load_settings_dbc

    rec = tmp_path / "rec.log"
    proc = _start(["run", "--config", str(CONFIG_ET17), "--interface", "virtual", "--channel",
                   f"ctrl-c-{os.getpid()}", "--record", str(rec)], tmp_path)
    _wait_for(lambda: _size(rec) > 20_000, proc)
    code, _, err = _interrupt(proc)
    assert code == 0 and "Traceback" not in err, err
    db = load_settings_dbc(load_settings(CONFIG_ET17))
    limits = db.get_message_by_name("PowerLimits")
    with can.LogReader(str(rec)) as reader:
        sent = [m for m in reader if m.arbitration_id == limits.frame_id and not m.is_rx]
    assert decode_signals(limits, sent[-1].data, decode_choices=False)["Status"] == 2  # FAULT


def test_ctrl_c_on_sim_writes_a_partial_summary(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    proc = _start(["sim", "endurance", "--out", str(out), "--no-plots"], tmp_path)
    _wait_for(lambda: _size(out / "can.log") > 2_000_000, proc)
    code, _, err = _interrupt(proc)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 130 and len(lines) == 1 and "Traceback" not in err, err
    assert "interrupted" in lines[0] and "partial" in lines[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["total_time_s"] > 0
    rows = (out / "signals.csv").read_text().splitlines()
    assert len(rows) > 10
    from sim_harness.replay.readers import read_frames

    frames = list(read_frames(out / "can.log"))  # the stream reads back whole
    assert frames[-1][0] <= summary["total_time_s"] + 1.0
    assert not list(out.glob("*.partial*"))


def test_the_simulators_can_log_reads_back_after_kill_9(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    proc = _start(["sim", "endurance", "--out", str(out), "--no-plots", "--quiet"], tmp_path)
    _wait_for(lambda: _size(out / "can.log") > 2_000_000, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    from sim_harness.replay.readers import read_frames

    frames = list(read_frames(out / "can.log"))  # a stream: what was written reads back
    assert len(frames) > 10_000
    stamps = [f[0] for f in frames]
    assert stamps == sorted(stamps)
    assert not (out / "summary.json").exists()  # the summary of a run is written at its end


def _children(pid: int) -> list[str]:
    """The child process ids of ``pid`` (Linux /proc; none where it cannot be read)."""
    try:
        return Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return []


def test_ctrl_c_on_validate_jobs_2_has_no_worker_tracebacks(tmp_path: Path) -> None:
    fx = build_cell(tmp_path / "fx")
    records = []
    for k in range(3000):  # far more work than the time to Ctrl-C, on either build
        p = tmp_path / f"rec{k:04d}.csv"
        shutil.copyfile(fx["cell_cal"], p)
        records.append(str(p))
    proc = _start(["validate", "battery", "--params", fx["cell"], "--jobs", "2",
                   "--json", str(tmp_path / "v.json"), "--data", *records], tmp_path)
    try:
        # the spawned workers (and multiprocessing's resource tracker) are running
        _wait_for(lambda: len(_children(proc.pid)) >= 3, proc)
        time.sleep(0.5)  # the workers import and take their first records
        assert proc.poll() is None, "finished before Ctrl-C: give it more records"
        code, _, err = _interrupt(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=120)  # the pipes closed whatever happened
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert lines == ["powerctl: interrupted"], err
    assert not (tmp_path / "v.json").exists()


def test_ctrl_c_on_replay_leaves_no_truncated_output(tmp_path: Path) -> None:
    out = tmp_path / "out.log"
    proc = _start(["replay", str(GOLDEN_LOG), "--config", str(CONFIG_ET17), "--out", str(out),
                   "--realtime", "--json", str(tmp_path / "r.json")], tmp_path)
    _wait_for(lambda: any(tmp_path.glob(".out.*")), proc)  # the output is being written
    code, _, err = _interrupt(proc)
    assert code == 130 and err.strip() == "powerctl: interrupted", err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# --- options that take effect -----------------------------------------------------------------


def _rows(path: Path) -> int:
    return len(path.read_text().splitlines()) - 1  # without the header


def test_replay_duration_and_signals_in_both_modes(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    base = ["replay", str(GOLDEN_LOG), "--config", str(CONFIG_ET17), "--out",
            str(tmp_path / "o.log"), "--quiet"]
    assert cli.main([*base, "--signals", str(tmp_path / "all.csv")]) == 0
    assert cli.main([*base, "--duration", "0.5", "--signals", str(tmp_path / "s.csv")]) == 0
    assert cli.main([*base, "--realtime", "--speed", "2", "--duration", "0.5",
                     "--signals", str(tmp_path / "r.csv")]) == 0
    capsys.readouterr()
    whole, stepped, realtime = (_rows(tmp_path / n) for n in ("all.csv", "s.csv", "r.csv"))
    assert 40 <= stepped <= 52 < whole  # 0.5 s of 10 ms ticks, not the whole log
    # real time honours --duration and writes the table too (ticks a stall skipped are absent)
    assert 1 <= realtime <= 52


def test_a_config_copied_elsewhere_says_paths_are_relative_to_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "et17.toml"
    shutil.copyfile(CONFIG_ET17, copy)
    assert cli.main(["check-config", str(copy)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "relative to its folder" in err and "dbc.files" in err, err


class _Terminal:
    """A stand-in stderr that says it is a terminal."""

    def __init__(self) -> None:
        self.text = ""

    def write(self, s: str) -> int:
        self.text += s
        return len(s)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return True


def test_progress_shows_on_a_terminal_only_and_not_when_quiet(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    from sim_harness import progress

    monkeypatch.delenv(progress.QUIET_ENV, raising=False)
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert list(progress.track(range(3), desc="work")) == [0, 1, 2]
    assert "work" in terminal.text
    progress.set_quiet(True)
    terminal.text = ""
    assert list(progress.track(range(3), desc="quiet")) == [0, 1, 2]
    progress.note("a stage")
    assert terminal.text == ""
    progress.set_quiet(False)
    piped = io.StringIO()
    monkeypatch.setattr(sys, "stderr", piped)
    assert list(progress.track(range(3), desc="piped")) == [0, 1, 2]
    progress.note("a stage")
    assert piped.getvalue() == ""


def _full_disk(args: argparse.Namespace) -> int:
    raise OSError(28, "No space left on device", "out/summary.json")


FULL_DISK = Command(help="a command whose disk is full", add_arguments=lambda p: None,
                    run=_full_disk)


def test_a_file_system_refusal_during_the_work_is_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(cli, "entry_points", lambda group: [
        SimpleNamespace(name="full-disk", value="tests.test_cli_contract:FULL_DISK")])
    assert cli.main(["full-disk"]) == 1
    assert capsys.readouterr().err == (
        "powerctl: error: out/summary.json: No space left on device\n")


def test_a_handled_ctrl_c_inside_exec_still_exits_130_under_python_m(tmp_path: Path) -> None:
    # CPython remembers an interrupt that escaped exec'd source (a dataclass created during an
    # import) and would end a `python -m` process by SIGINT although the command returned 130
    (tmp_path / "interrupted_in_exec.py").write_text(
        "import sys\n"
        "from controller.cli_contract import report_interrupted\n"
        "def main():\n"
        "    try:\n"
        "        exec('raise KeyboardInterrupt')\n"
        "    except KeyboardInterrupt:\n"
        "        return report_interrupted()\n"
        "sys.exit(main())\n")
    proc = subprocess.run([sys.executable, "-m", "interrupted_in_exec"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 130 and proc.stderr.strip() == "powerctl: interrupted", proc
