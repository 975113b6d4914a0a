"""``powerctl resim``: per-log comparison, aggregation, gate, cache, failures, reference runs.

The logs are short synthetic drives (``sim_harness.synthetic``); the changed set-up is ET-17 with
a cell parameter file whose R0 table is 1.3 × the Molicel P50B's (an aged-cell what-if), written
to a temporary folder with absolute paths to the repository's DBC and motor files.
"""

from __future__ import annotations

import io
import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cantools.database.can import Database

from controller.cli import main
from controller.config.loader import load_settings
from controller.config.settings import Settings
from controller.errors import DataError, InputError
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.progress import QUIET_ENV, items
from sim_harness.replay.engine import replay_stepped
from sim_harness.replay.readers import read_frames
from sim_harness.resim import identity
from sim_harness.resim.compare import WHERE_BINS, compare_signal
from sim_harness.resim.engine import LocalEngine
from sim_harness.resim.gate import parse_condition
from sim_harness.resim.outputs import RunOutputs
from sim_harness.resim.run import Request, collect_logs, run_resim
from sim_harness.resim.signals import decode_column, metric_names, published_signals
from sim_harness.synthetic import write_log
from tests.can_helpers import decode_signals
from tests.conftest import CONFIG_ET17, REPO

LOG_S = 20.0


def write_config(folder: Path, name: str, cell_file: str, r0_scale: float = 1.0) -> Path:
    """ET-17 with absolute paths, its cell file copied to ``cell_file`` with R0 × ``r0_scale``."""
    cell = json.loads((REPO / "config" / "cells" / "molicel_p50b.json").read_text())
    cell["r0_ohm"]["values"] = [[v * r0_scale for v in row] for row in cell["r0_ohm"]["values"]]
    (folder / cell_file).write_text(json.dumps(cell, indent=1))
    text = CONFIG_ET17.read_text()
    text = text.replace('"../dbc/', f'"{REPO}/dbc/').replace('"motors/', f'"{REPO}/config/motors/')
    text = text.replace('"cells/molicel_p50b.json"', f'"{cell_file}"')
    path = folder / name
    path.write_text(text)
    return path


def write_logs(root: Path, count: int, duration_s: float) -> Path:
    """``root/logs/drive<seed>.log``: ``count`` synthetic ET-17 drives of ``duration_s``."""
    logs = root / "logs"
    logs.mkdir()
    settings = load_settings(CONFIG_ET17)
    for seed in range(count):
        write_log(settings, logs / f"drive{seed}.log", duration_s, seed=seed)
    return logs


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("resim")
    logs = write_logs(root, 3, LOG_S)
    (logs / "corrupt.log").write_text("(1000.000000) can0 301#0102030405060708 R\nnot a frame\n")
    (logs / "empty.log").write_text("")
    (logs / "junk.asc").write_text("not a vector log\n")  # python-can reads it as no frames
    return {
        "root": root,
        "logs": logs,
        "aged": write_config(root, "aged.toml", "aged_cell.json", 1.3),
        "same": write_config(root, "same.toml", "same_cell.json", 1.0),
    }


def resim(archive: dict[str, Any], out: Path, config: Path, against: Path | None = None,
          reference: Path | None = None, logs: str = "drive*.log",
          fail_if: tuple[str, ...] = ()) -> Any:
    request = Request(logs=[str(archive["logs"] / logs)], config=str(config), out=out,
                      against=str(against) if against else None,
                      reference=str(reference) if reference else None, fail_if=fail_if)
    return run_resim(request, LocalEngine())


def tree(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` but the timing record, by relative path."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "timing.json"}


# ---------------------------------------------------------------- decoding and comparison


def test_bulk_decoding_matches_cantools(et17_settings: Settings, et17_db: Database) -> None:
    specs = published_signals(Controller(et17_settings, et17_db))
    keys = {s.key for s in specs}
    for name in ("DischargeCurrentLimit", "ChargeCurrentLimit", "DischargePowerLimit",
                 "ChargePowerLimit", "ActiveConstraint", "Status", "MotorCurrentLimitRL",
                 "MotorConstraintRR", "Max_DC_Current_RL", "Max_AC_Brake_Current_RR"):
        assert name in keys
    assert not keys & {"Counter", "Checksum"}
    rng = random.Random(7)
    for spec in specs:
        message = et17_db.get_message_by_name(spec.message)
        rows = [bytes(rng.randrange(256) for _ in range(spec.frame_length)) for _ in range(64)]
        got = decode_column(spec, np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(
            64, spec.frame_length))
        want = [decode_signals(message, r, decode_choices=False, scaling=True)[spec.signal]
                for r in rows]
        assert got.tolist() == pytest.approx(want, rel=0, abs=1e-9), spec.key


def test_compare_signal_metrics() -> None:
    base = np.array([10.0, 10.0, 10.0, 10.0, np.nan, 12.0, 12.0, 12.0])
    conf = np.array([10.0, 9.0, 9.0, 10.0, 11.0, 12.0, 15.0, 12.0])
    m = compare_signal(conf, base, 0.01, "A", None)
    assert m["ticks_differ"] == 4  # ticks 1, 2, 4 (a value against none) and 6
    assert m["differ_fraction"] == 0.5
    assert m["first_differ_s"] == 0.01
    assert m["max_abs_a"] == 3.0
    assert m["ticks_valued"] == 7
    assert m["mean_abs_a"] == pytest.approx(5.0 / 7)
    assert m["mean_diff_a"] == pytest.approx(1.0 / 7)
    assert sum(m["where_ticks_differ"]) == 4 and len(m["where_ticks_differ"]) == WHERE_BINS
    choices = {"0": "NONE", "7": "CELL_CURRENT", "10": "BMS_LIMIT"}
    r = compare_signal(np.array([0.0, 7.0, 7.0, 10.0]), np.array([0.0, 0.0, 10.0, 10.0]), 0.01,
                       "", choices)
    assert r["kind"] == "enumeration" and "max_abs" not in r
    assert r["changes"] == [{"from": "BMS_LIMIT", "to": "CELL_CURRENT", "ticks": 1, "time_s": 0.01},
                            {"from": "NONE", "to": "CELL_CURRENT", "ticks": 1, "time_s": 0.01}]
    same = compare_signal(conf, conf.copy(), 0.01, "kW", None)
    assert same["ticks_differ"] == 0 and same["first_differ_s"] is None
    assert same["max_abs_kw"] == 0.0


def test_outputs_file_is_deterministic_and_checked(archive: dict[str, Any]) -> None:
    from sim_harness.resim.identity import setup_identity
    from sim_harness.resim.job import SetupRef, replay_setup

    settings = load_settings(CONFIG_ET17)
    ref = SetupRef(str(CONFIG_ET17), setup_identity(str(CONFIG_ET17), settings).fingerprint)
    log = str(archive["logs"] / "drive0.log")
    a, b = replay_setup(ref, log), replay_setup(ref, log)
    assert a.to_bytes() == b.to_bytes() and a.sha256 == b.sha256
    back = RunOutputs.from_bytes(a.to_bytes(), "x.zip")
    assert back.sha256 == a.sha256
    assert back.held("DischargeCurrentLimit").tolist() == a.held("DischargeCurrentLimit").tolist()
    assert abs(a.ticks - LOG_S / 0.01) <= 1  # one tick per 10 ms of log
    with pytest.raises(DataError, match=r"x\.zip: not a resim outputs file"):
        RunOutputs.from_bytes(b"not a zip", "x.zip")


def test_held_values_match_per_frame_cantools_decoding(archive: dict[str, Any]) -> None:
    """The captured, bulk-decoded signals equal decoding every sent PowerLimits frame with
    cantools, tick by tick (an independent path through the same replay)."""
    from sim_harness.resim.identity import setup_identity
    from sim_harness.resim.job import SetupRef, replay_setup

    settings = load_settings(CONFIG_ET17)
    db = load_settings_dbc(settings)
    log = str(archive["logs"] / "drive1.log")
    outputs = replay_setup(
        SetupRef(str(CONFIG_ET17), setup_identity(str(CONFIG_ET17), settings).fingerprint), log)
    message = db.get_message_by_name("PowerLimits")
    per_tick: list[dict[str, Any]] = []

    def sink(frames: list[Any]) -> None:
        row: dict[str, Any] = {}
        for f in frames:
            if f.arbitration_id == message.frame_id:
                row = decode_signals(message, f.data, decode_choices=False)
        per_tick.append(row)

    replay_stepped(Controller(settings, db), read_frames(log), None, on_tick_outputs=sink)
    assert len(per_tick) == outputs.ticks
    for name in ("DischargeCurrentLimit", "DischargePowerLimit", "ActiveConstraint", "Status"):
        assert outputs.held(name).tolist() == pytest.approx([r[name] for r in per_tick]), name


# ---------------------------------------------------------------- whole runs


def test_identical_setups_report_no_difference(archive: dict[str, Any], tmp_path: Path) -> None:
    run = resim(archive, tmp_path / "out", CONFIG_ET17, archive["same"],
                fail_if=("*.ticks_differ > 0",))
    assert run.exit_code == 0
    assert [r["status"] for r in run.results] == ["ok"] * 3
    for r in run.results:
        assert r["identical"]
        assert r["config"]["outputs_sha256"] == r["baseline"]["outputs_sha256"]
        assert r["config"]["frames_in"] > 1000 and r["config"]["frames_out"] > 1000
    assert run.summary["gate"]["passed"]
    assert all(s["ticks_differ"] == 0 for s in run.summary["signals"].values())


def test_changed_cell_file_differences_and_gate(archive: dict[str, Any], tmp_path: Path) -> None:
    out = tmp_path / "out"
    run = resim(archive, out, archive["aged"], CONFIG_ET17,
                fail_if=("DischargePowerLimit.max_abs_kw > 0.5", "Status.ticks_differ > 0"))
    assert run.exit_code == 1
    power = run.summary["signals"]["DischargePowerLimit"]
    assert power["logs_differ"] == 3 and power["max_abs_kw"] > 0.5
    assert run.summary["signals"]["SocEstimate"]["ticks_differ"] > 0
    gate = run.summary["gate"]
    assert not gate["passed"]
    assert sorted({v["log"] for v in gate["violations"]}) == [r["log"] for r in run.results]
    assert {v["condition"] for v in gate["violations"]} == {"DischargePowerLimit.max_abs_kw > 0.5"}
    first = run.results[0]["signals"]["DischargePowerLimit"]
    assert first["first_differ_s"] is not None and 0 < first["differ_fraction"] <= 1
    # the files of the run
    manifest = json.loads((out / "manifest.json").read_text())
    assert [e["status"] for e in manifest["logs"]] == ["ok"] * 3
    roles = [f["role"] for f in manifest["config"]["files"]]
    assert roles == ["config", "dbc", "dbc", "dbc", "cell_params", "motor_thermal_params"]
    for e in manifest["logs"]:
        assert (out / e["result"]).is_file() and (out / e["outputs"]).is_file()
    report = (out / "report.md").read_text()
    assert "open loop" in report and "## DischargePowerLimit (kW)" in report
    assert "## Gate" in report and "FAILED" in report
    assert (out / "differences.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    timing = json.loads((out / "timing.json").read_text())
    assert timing["logs_run"] == 3 and timing["per_log"][0]["host"]
    assert "host" not in (out / "summary.json").read_text()


def test_failing_logs_are_reported_and_do_not_stop_the_others(archive: dict[str, Any],
                                                              tmp_path: Path) -> None:
    run = resim(archive, tmp_path / "out", archive["aged"], CONFIG_ET17, logs="*.*")
    status = {Path(r["log"]).name: r for r in run.results}
    assert [status[f"drive{i}.log"]["status"] for i in range(3)] == ["ok"] * 3
    corrupt, empty = status["corrupt.log"], status["empty.log"]
    assert corrupt["status"] == empty["status"] == "failed"
    assert "corrupt.log:2: not a candump frame line" in corrupt["reason"]
    # the reason is the log reader's own (the one loader of CAN logs, as `replay` says it)
    assert "empty.log: no CAN frames in the file" in empty["reason"]
    junk = status["junk.asc"]
    assert junk["status"] == "failed" and "junk.asc: no CAN frames" in junk["reason"]
    for r in (corrupt, empty, junk):
        assert "\n" not in r["reason"]
    assert run.summary["logs"] == {"total": 6, "compared": 3, "identical": 0, "differ": 3,
                                   "failed": 3}
    assert run.exit_code == 0  # no gate: the failures are reported, not a verdict
    gated = resim(archive, tmp_path / "gated", archive["aged"], CONFIG_ET17, logs="*.log",
                  fail_if=("Status.ticks_differ > 0",))
    assert gated.exit_code == 1 and gated.summary["gate"]["violations"] == []
    assert len(gated.summary["gate"]["unevaluated"]) == 2


def test_rerun_uses_the_cache_and_a_changed_file_or_controller_invalidates_it(
        archive: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    folder = tmp_path / "setup"
    folder.mkdir()
    against = write_config(folder, "base.toml", "base_cell.json", 1.0)
    first = resim(archive, out, archive["aged"], against)
    before = tree(out)
    again = resim(archive, out, archive["aged"], against)
    assert again.cached == 3 and again.timing["logs_run"] == 0
    assert tree(out) == before
    # a changed file the baseline points to: new keys, recomputed
    write_config(folder, "base.toml", "base_cell.json", 1.1)
    changed = resim(archive, out, archive["aged"], against)
    assert changed.cached == 0 and changed.timing["logs_run"] == 3
    assert {r["key"] for r in changed.results}.isdisjoint({r["key"] for r in first.results})
    # a new controller version (another source hash): recomputed as well
    from controller import _compiled

    sources = _compiled.package_sources()
    monkeypatch.setattr(_compiled, "package_sources",
                        lambda: {**sources, "limits/calculator.py": "0" * 64})
    identity.controller_version.cache_clear()
    try:
        assert identity.controller_version_id() != first.summary["controller_id"]
        newer = resim(archive, out, archive["aged"], against)
        assert newer.cached == 0 and newer.timing["logs_run"] == 3
    finally:
        monkeypatch.undo()
        identity.controller_version.cache_clear()


def test_reference_run_compares_against_stored_outputs(archive: dict[str, Any],
                                                       tmp_path: Path) -> None:
    ref = tmp_path / "release"
    base = resim(archive, ref, CONFIG_ET17, archive["aged"])
    same = resim(archive, tmp_path / "same", CONFIG_ET17, reference=ref,
                 fail_if=("*.ticks_differ > 0",))
    assert same.exit_code == 0 and all(r["identical"] for r in same.results)
    assert same.summary["baseline"]["reference"] == str(ref)
    other = resim(archive, tmp_path / "other", archive["aged"], reference=ref)
    for a, b in zip(base.results, other.results, strict=True):
        # the same pair of set-ups, the other way round: the same magnitudes, the sign flipped
        sa, sb = a["signals"]["DischargePowerLimit"], b["signals"]["DischargePowerLimit"]
        assert sb["max_abs_kw"] == sa["max_abs_kw"]
        assert sb["mean_diff_kw"] == pytest.approx(-sa["mean_diff_kw"])
    missing = resim(archive, tmp_path / "missing", CONFIG_ET17, reference=ref, logs="*.log")
    reasons = {Path(r["log"]).name: r.get("reason", "") for r in missing.results}
    assert "no log with this content in the reference run" in reasons["corrupt.log"]


def test_controller_version_does_not_depend_on_what_was_imported(
        archive: dict[str, Any]) -> None:
    """A fresh process (a new worker, nothing imported yet) computes the same version as this
    one, which has run a replay (and imported whatever that imports lazily)."""
    import subprocess
    import sys

    from sim_harness.resim.job import SetupRef, replay_setup

    fp = identity.setup_identity(str(CONFIG_ET17), load_settings(CONFIG_ET17)).fingerprint
    replay_setup(SetupRef(str(CONFIG_ET17), fp), str(archive["logs"] / "drive0.log"))
    identity.controller_version.cache_clear()
    code = ("from sim_harness.resim.identity import controller_version_id;"
            " print(controller_version_id())")
    fresh = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           cwd=REPO, timeout=120, check=True).stdout.strip()
    assert fresh == identity.controller_version_id()


def test_controller_version_names_build_and_sources() -> None:
    v = identity.controller_version()
    assert v["package"] and len(v["sources_sha256"]) == 64
    assert v["build"] == "python" or v["build"].startswith("mypyc ")
    assert set(v["libraries"]) == {"numpy", "cantools", "python-can"}
    k = identity.cache_key("a" * 64, "b" * 64, {"against": "c" * 64}, "d" * 64)
    assert k != identity.cache_key("a" * 64, "b" * 64, {"against": "c" * 64}, "e" * 64)


# ---------------------------------------------------------------- command line, gate grammar


def test_gate_grammar() -> None:
    metrics = {"DischargeCurrentLimit": metric_names("A", False),
               "ActiveConstraint": metric_names("", True)}
    c = parse_condition(" DischargeCurrentLimit.max_abs_a >= 5e-1 ", metrics)
    assert (c.signal, c.metric, c.op, c.threshold) == ("DischargeCurrentLimit", "max_abs_a",
                                                         ">=", 0.5)
    assert c.holds(0.5) and not c.holds(0.4)
    assert parse_condition("*.first_differ_s < 60", metrics).signal == "*"
    for bad, message in (
        ("DischargeCurrentLimit.max_abs_a >> 5", "expected SIGNAL.METRIC OP NUMBER"),
        ("DischargeCurrentLimit > 5", "expected SIGNAL.METRIC OP NUMBER"),
        ("DischargeCurrentLimit.max_abs_a > five", "expected SIGNAL.METRIC OP NUMBER"),
        ("Nope.max_abs_a > 5", "unknown signal 'Nope'"),
        ("DischargeCurrentLimit.max_abs_kw > 5", "has no metric 'max_abs_kw'"),
        ("ActiveConstraint.max_abs > 0", "has no metric 'max_abs'"),
        ("*.bogus > 0", "no signal has the metric 'bogus'"),
    ):
        with pytest.raises(InputError, match=message):
            parse_condition(bad, metrics)


@pytest.mark.parametrize("extra, message", [
    (["--fail-if", "DischargeCurrentLimit.max_abs_a => 5"], "expected SIGNAL.METRIC OP NUMBER"),
    (["--fail-if", "Nope.ticks_differ > 0"], "unknown signal 'Nope'"),
    (["--workers", "2"], "--workers and --scheduler need --engine dask"),
    (["--engine", "dask", "--workers", "0"], "--workers: 0: expected a whole number >= 1"),
])
def test_bad_arguments_are_one_line_exit_2(archive: dict[str, Any], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str], extra: list[str],
                                           message: str) -> None:
    code = main(["resim", "--logs", str(archive["logs"] / "drive0.log"), "--config",
                 str(CONFIG_ET17), "--against", str(archive["same"]), "--out",
                 str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1


def test_bad_inputs_are_one_line_exit_2(archive: dict[str, Any], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    base = ["resim", "--config", str(CONFIG_ET17), "--out", str(tmp_path / "o")]
    cases = [
        (["--logs", str(tmp_path / "none" / "*.log"), "--against", str(archive["same"])],
         "no file matches"),
        (["--logs", str(tmp_path / "missing.log"), "--against", str(archive["same"])],
         "no such file or directory"),
        (["--logs", str(archive["logs"]), "--reference", str(tmp_path)], "no manifest.json"),
        (["--logs", str(archive["logs"]), "--against", str(tmp_path / "nope.toml")],
         "nope.toml: file not found"),
    ]
    for args, message in cases:
        code = main([*base, *args])
        err = capsys.readouterr().err
        assert code == 2, args
        assert message in err and len(err.strip().splitlines()) == 1, err


def test_cli_prints_the_summary_and_exits_1_on_the_gate(archive: dict[str, Any], tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    code = main(["resim", "--logs", str(archive["logs"] / "drive*.log"), "--config",
                 str(archive["aged"]), "--against", str(CONFIG_ET17), "--out",
                 str(tmp_path / "o"), "--fail-if", "DischargePowerLimit.max_abs_kw > 0.5"])
    out = capsys.readouterr()
    assert code == 1
    assert "resim: 3 logs: 3 compared" in out.out
    assert "gate: FAILED on 3 log(s):" in out.out
    assert "DischargePowerLimit.max_abs_kw > 0.5 (DischargePowerLimit = " in out.out
    assert out.err == ""  # progress is quiet when stderr is not a terminal


def test_collect_logs_from_folders_and_globs(archive: dict[str, Any]) -> None:
    logs = archive["logs"]
    from_dir = collect_logs([str(logs)])
    assert [Path(p).name for p in from_dir] == ["corrupt.log", "drive0.log", "drive1.log",
                                                "drive2.log", "empty.log", "junk.asc"]
    assert collect_logs([str(logs / "drive*.log"), str(logs / "drive0.log")]) == from_dir[1:4]


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_lines_on_a_terminal_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(QUIET_ENV, raising=False)
    piped = io.StringIO()
    monkeypatch.setattr("sys.stderr", piped)
    with items(2, desc="re-simulating", unit="log") as done:
        done("a.log: identical")
        done("b.log: 3 signals differ")
    assert piped.getvalue() == ""
    tty = _Tty()
    monkeypatch.setattr("sys.stderr", tty)
    with items(2, desc="re-simulating", unit="log") as done:
        done("a.log: identical")
        done("")
    text = tty.getvalue()
    assert "a.log: identical" in text and "re-simulating" in text
    monkeypatch.setenv(QUIET_ENV, "1")  # --quiet
    quiet = _Tty()
    monkeypatch.setattr("sys.stderr", quiet)
    with items(1, desc="re-simulating", unit="log") as done:
        done("a.log: identical")
    assert quiet.getvalue() == ""


def test_summary_aggregates_over_logs() -> None:
    from sim_harness.resim.report import report_lines, summarize

    def result(log: str, ticks: int, max_a: float, mean_a: float, valued: int, differ: int,
               changes: list[dict[str, Any]]) -> dict[str, Any]:
        where = [0] * WHERE_BINS
        where[0] = differ
        return {"log": log, "status": "ok", "ticks": ticks, "duration_s": ticks * 0.01,
                "identical": differ == 0, "signals": {
                    "DischargeCurrentLimit": {
                        "unit": "A", "kind": "numeric", "ticks_differ": differ,
                        "differ_fraction": differ / ticks,
                        "first_differ_s": 0.0 if differ else None,
                        "max_abs_a": max_a, "mean_abs_a": mean_a, "mean_diff_a": -mean_a,
                        "ticks_valued": valued, "where_ticks_differ": where},
                    "ActiveConstraint": {
                        "unit": "", "kind": "enumeration", "ticks_differ": differ,
                        "differ_fraction": differ / ticks, "first_differ_s": None,
                        "changes": changes, "where_ticks_differ": where}}}

    c1 = [{"from": "NONE", "to": "CELL_CURRENT", "ticks": 30, "time_s": 0.3}]
    c2 = [{"from": "NONE", "to": "CELL_CURRENT", "ticks": 10, "time_s": 0.1},
          {"from": "BMS_LIMIT", "to": "NONE", "ticks": 20, "time_s": 0.2}]
    results = [result("a.log", 100, 4.0, 1.0, 100, 30, c1),
               result("b.log", 300, 9.5, 2.0, 300, 30, c2),
               {"log": "c.log", "status": "failed", "reason": "c.log: no CAN data frames"}]
    header = {"config": {"config": "a.toml", "fingerprint": "f" * 64},
              "baseline": {"config": "b.toml", "fingerprint": "e" * 64},
              "controller": identity.controller_version(), "controller_id": "0" * 64}
    s = summarize(results, header, None)
    d = s["signals"]["DischargeCurrentLimit"]
    assert s["logs"] == {"total": 3, "compared": 2, "identical": 0, "differ": 2, "failed": 1}
    assert d["max_abs_a"] == 9.5 and d["max_abs_log"] == "b.log"
    assert d["mean_abs_a"] == pytest.approx((1.0 * 100 + 2.0 * 300) / 400)
    assert d["differ_fraction"] == pytest.approx(60 / 400)
    # the first 2 % of each log: 2 + 6 ticks, all 60 differing ticks put there
    assert d["where_differ_fraction"][0] == pytest.approx(60 / 8)
    a = s["signals"]["ActiveConstraint"]["changes"]
    assert a == [{"from": "NONE", "to": "CELL_CURRENT", "ticks": 40, "time_s": 0.4},
                 {"from": "BMS_LIMIT", "to": "NONE", "ticks": 20, "time_s": 0.2}]
    assert s["failed"] == [{"log": "c.log", "reason": "c.log: no CAN data frames"}]
    text = "\n".join(report_lines(s, results))
    assert "| DischargeCurrentLimit | A | 2 of 2 | 15 % | 9.5 | 1.75 | -1.75 | `b.log` |" in text
    assert "| NONE | CELL_CURRENT | 40 | 0.4 s |" in text
    assert "| `c.log` | c.log: no CAN data frames |" in text
