"""Every command, every option, every kind of bad input: one table, walked from the parser.

The parser is the list of what a user is shown (``--help``); :data:`ROWS` says, per command, a
valid invocation on the tiny fixtures of ``tests/cli_fixtures.py``, the option sets that run with
it, the inputs that must be refused (with what the one line says), and why an option is not run
here. The tests check that

* every command and every option it shows has a row entry (a new command or option fails until
  it has one: joining the table is adding a row),
* every typed path argument refuses each kind of bad path (missing, a directory, empty, junk
  content, unknown suffix, no folder to write into) with exit 2, one printable line, no
  traceback and no file left behind, before any long work,
* each valid invocation and option set exits as expected, without a traceback, and
* each refused input gives exit 2 and one line naming what was wrong.

Commands run in-process (``controller.cli.main``), in a fresh folder that is also the current
directory, so that everything a command writes lands where the test can see it.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from controller.cli import build_parser, main
from controller.cli_contract import InputDir, InputFile, InputPath, OutputDir, OutputFile
from sim_harness.bench.suite import SECTIONS
from tests.cli_fixtures import build

Value = str | list[str] | bool | None  # None in an override: leave the option out

NEEDS_DATA = "needs the Panasonic data set (../shared/data); its own test module runs it"


@dataclass(frozen=True)
class Row:
    """One command of the table (values: '{name}' = a fixture, '{out}' = the run's folder)."""

    base: dict[str, Value]
    #: option sets run on top of ``base`` (each: one run, expected to exit ``exit_code``)
    variants: tuple[dict[str, Value], ...] = ()
    #: overrides of ``base`` that must be refused: (options, a fragment of the one line)
    refused: tuple[tuple[dict[str, Value], str], ...] = ()
    #: options not run here, and why
    skip: dict[str, str] = field(default_factory=dict)
    #: None: ``base`` and the variants run; else why they do not
    not_run: str | None = None
    exit_code: int = 0


def _free_port() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return str(s.getsockname()[1])


ROWS: dict[tuple[str, ...], Row] = {
    ("check-config",): Row(base={"config": "{et17}"}),
    ("run",): Row(
        base={"--config": "{et17}", "--interface": "virtual", "--max-ticks": "3"},
        variants=({"--channel": "cli-table", "--bitrate": "500000", "--record": "{out}/rec.log",
                   "--verbose": True},
                  {"--telemetry": True, "--telemetry-port": "{port}",
                   "--bus-option": ["preserve_timestamps="]}),
        refused=(({"--interface": "typo"}, "unknown python-can interface 'typo'"),
                 ({"--bus-option": ["port"]}, "expected KEY=VALUE"),
                 ({"--telemetry-port": "{port}"}, "needs --telemetry"),
                 ({"--max-ticks": "0"}, "--max-ticks"),
                 ({"--record": "{out}/rec.xyz"}, "ending in .log")),
    ),
    ("replay",): Row(
        base={"log": "{golden}", "--config": "{et17}", "--out": "{out}/out.log"},
        variants=({"--stepped": True, "--duration": "2", "--json": "{out}/r.json",
                   "--signals": "{out}/s.csv", "--quiet": True},
                  {"--realtime": True, "--speed": "50", "--duration": "0.5",
                   "--signals": "{out}/rs.csv", "--out": "{out}/out.asc"}),
        refused=(({"--speed": "2"}, "with --realtime"),
                 ({"--realtime": True, "--speed": "0"}, "--speed"),
                 ({"--duration": "-1"}, "--duration")),
    ),
    ("margin",): Row(
        base={"--config": "{et17}", "--log": "{simdir}"},
        variants=({"--vehicle": "{repo}/config/vehicles/et17_vehicle.toml",
                   "--json": "{out}/m.json"},),
    ),
    ("bench",): Row(
        # every section skipped: the options are parsed, the record written, nothing timed
        base={"--skip": list(SECTIONS), "--quick": True, "--work-dir": "{out}/bench",
              "--quiet": True},
        variants=({"--config": "{et17}", "--json": "{out}/b.json",
                   "--bench-python": "{python}", "--car-python": "{python}"},),
        refused=(({"--skip": ["nosuch"]}, "--skip"),),
        skip={"--profile": "profiles the control step for a minute: tests/test_perf_budgets.py"},
    ),
    ("monitor",): Row(
        # nothing publishes here: --once waits its timeout and says so (exit 1)
        base={"--once": True, "--timeout": "0.3", "--port": "{port}"},
        variants=({"--config": "{et17}", "--key": "powerctl/cli-table/state", "--json": True,
                   "--zenoh-config": "{zenoh_config}"},),
        refused=(({"--once": None, "--timeout": None, "--json": True}, "only with --once"),
                 ({"--refresh-hz": "2"}, "--refresh-hz"),
                 ({"--key": "a//b"}, "--key")),
        skip={"--connect": "needs a Zenoh peer to connect to: tests/test_telemetry_monitor.py"},
        exit_code=1,
    ),
    ("report",): Row(
        # the thermal section needs no data set (tests/test_report.py runs every section)
        base={"--out": "{out}/reports", "--only": ["thermal"], "--quick": True, "--quiet": True,
              "--car-python": "{python}"},
        variants=({"--jobs": "1", "--data-dir": "{fixtures}"},),
        refused=(({"--only": ["nosuch"]}, "--only"), ({"--jobs": "0"}, "--jobs")),
    ),
    ("resim",): Row(
        base={"--logs": ["{golden}"], "--config": "{et17}", "--against": "{et17}",
              "--out": "{out}/resim"},
        variants=({"--fail-if": ["DischargeCurrentLimit.max_abs_a > 5"], "--quiet": True},),
        refused=(({"--fail-if": ["DischargeCurrentLimit.max_abs_a >> 5"]},
                  "expected SIGNAL.METRIC OP NUMBER"),
                 ({"--workers": "2"}, "need --engine dask")),
        skip={"--engine": "starts a Dask cluster: tests/test_resim_dask.py",
              "--workers": "with --engine dask: tests/test_resim_dask.py",
              "--scheduler": "needs a running Dask scheduler: tests/test_resim_dask.py",
              "--reference": "needs an earlier run's folder: tests/test_resim.py"},
    ),
    ("fit", "battery"): Row(
        base={"--out": "{out}/cell.json", "--drive": "{cell_cal}", "--ocv": "{ocv}",
              "--capacity-ah": "{capacity}"},
        variants=({"--n-rc": "1", "--name": "tiny", "--soc0": "1", "--knots": "3",
                   "--chemistry": "nmc", "--voltage-min-v": "2.5", "--voltage-max-v": "4.2",
                   "--quiet": True},),
        refused=(({"--capacity-ah": "3000"}, "mAh"),
                 ({"--max-pulse-c-rate": "2", "--ocv-mode": "c20", "--free-tau": True,
                   "--temperatures": ["25"], "--no-current-delay": True,
                   "--data-dir": "{fixtures}"}, "not an option of the drive-record route"),
                 ({"--drive": None, "--ocv": "{ocv}"}, "add --drive")),
        skip={o: NEEDS_DATA for o in ("--data-dir", "--max-pulse-c-rate", "--ocv-mode",
                                      "--free-tau", "--temperatures", "--no-current-delay")},
    ),
    ("fit", "thermal"): Row(
        base={"--data": "{motor_a}"},
        variants=({"--config": "{motor}", "--out": "{out}/motor.toml", "--json": "{out}/t.json",
                   "--validate": "{motor_b}", "--target-node": "winding_outer",
                   "--prior-k": "0.2", "--quiet": True},),
        refused=(({"--prior-k": "-1"}, "--prior-k"),),
    ),
    ("fit", "vehicle"): Row(
        base={"--data": ["{trip}"], "--mass-kg": "1500", "--out": "{out}/v.json"},
        variants=({"--model": "baseline", "--name": "car", "--validate": ["{trip}"],
                   "--quality": True, "--quiet": True},),
        refused=(({"--mass-kg": "-5"}, "--mass-kg"),),
    ),
    ("validate", "battery"): Row(
        base={"--params": "{cell}", "--data": ["{cell_cal}"], "--jobs": "1"},
        variants=({"--data": ["{cell_cal}", "{cell_val}"], "--jobs": "2", "--json": "{out}/v.json",
                   "--initial-soc": "1", "--settle-s": "10", "--ekf-settings": "{et17}",
                   "--soc-process-noise": "1e-6", "--rc-process-noise-v": "1e-4",
                   "--voltage-noise-v": "0.02", "--initial-soc-sigma": "0.2",
                   "--initial-rc-sigma-v": "0.02", "--quiet": True},
                  {"--no-ekf": True, "--no-measurement-chain": True},
                  {"--seed-slow-branches": True},
                  {"--fit-start-state": True, "--no-ekf": True},
                  {"--measurement-interval-s": "5"}),
        refused=(({"--temperatures": ["25"]}, "--drive-cycles"),
                 ({"--jobs": "0"}, "--jobs"),
                 ({"--initial-soc": "1.5"}, "--initial-soc"),
                 ({"--voltage-noise-v": "0"}, "--voltage-noise-v must be > 0"),
                 ({"--model-error-noise-scale": "2"}, "needs the file's voltage_margin"),
                 ({"--model-error-bias-tau-s": "20"}, "needs the file's voltage_margin"),
                 ({"--measurement-interval-s": "-1"}, "--measurement-interval-s must be >= 0"),
                 ({"--initial-slow-sigma-v": "5"}, "--initial-slow-sigma-v must be <= 1"),
                 ({"--initial-slow-sigma-v": "0.01"}, "has no branch to act on"),
                 ({"--split": "{repo}/config/splits/panasonic_18650pf.toml"},
                  "--split selects among the drive cycles"),
                 ({"--roles": ["train"]}, "--roles")),
        skip={"--drive-cycles": NEEDS_DATA, "--data-dir": NEEDS_DATA},
    ),
    ("validate", "limits"): Row(
        base={"--params": "{cell}", "--data": ["{cell_cal}"], "--json": "{out}/l.json",
              "--jobs": "1", "--tick-stride": "20", "--quiet": True},
        variants=({"--config": "{et17}", "--plots": "{out}/plots",
                   "--no-measurement-chain": True, "--initial-soc": "1"},),
        refused=(({"--initial-soc": "1.5"}, "--initial-soc"),
                 ({"--tick-stride": "0"}, "--tick-stride")),
        skip={"--data-dir": NEEDS_DATA,
              "--calibrate-out": "needs a record with enough windows per SoC band:"
                                 " tests/test_validate_limits.py"},
    ),
    ("validate", "vehicle"): Row(
        base={"--params": "{vehicle}", "--data": ["{trip}"]},
        variants=({"--json": "{out}/v.json", "--battery": "{cell}", "--series": "96",
                   "--quality": True, "--quiet": True},),
        refused=(({"--series": "96"}, "--battery"),),
    ),
    ("thermal", "describe"): Row(base={"--config": "{et17}"}),
    ("thermal", "check"): Row(
        base={"--config": "{et17}", "--duration": "30", "--dt": "0.5"},
        variants=({"--current": "100", "--coolant": "30", "--plot": "{out}/c.png",
                   "--json": "{out}/c.json"},),
        refused=(({"--current": "5000", "--duration": "1800"}, "thermal runaway"),
                 ({"--current": "-5"}, "--current"),
                 ({"--dt": "0"}, "--dt")),
    ),
    ("sim", "endurance"): Row(
        base={"--out": "{out}/sim", "--duration": "3", "--quiet": True},
        variants=({"--config": "{et17}", "--sim-config": "{repo}/config/sim/et17_endurance.toml",
                   "--seed": "3", "--laps": "1", "--no-plots": True, "--stage-times": True},
                  {"--telemetry": True, "--telemetry-port": "{port}", "--no-plots": True}),
        refused=(({"--duration": "-5"}, "--duration"), ({"--laps": "0"}, "--laps"),
                 ({"--telemetry-port": "70000", "--telemetry": True}, "--telemetry-port")),
    ),
    ("diagnose", "battery"): Row(
        base={"--data": ["{cell_cal}"], "--validate": ["{cell_val}"], "--ocv": "{ocv}",
              "--capacity-ah": "{capacity}", "--json": "{out}/d.json", "--max-steps": "0",
              "--quiet": True},
        variants=({"--plots": "{out}/plots", "--min-gain": "0.2", "--max-steps": "1",
                   "--params": "{cell}", "--save-params": "{out}/cell.json",
                   "--initial-soc": "1", "--fit-period-s": "2", "--score": ["{cell_mat}"],
                   "--choose-by": "per-record"},
                  {"--control-data": ["{cell_cal}"], "--control-validate": ["{cell_val}"],
                   "--swap": True, "--max-steps": "2"},
                  {"--budget": True, "--data": None, "--ocv": None, "--capacity-ah": None,
                   "--max-steps": None, "--params": "{cell}", "--json": "{out}/budget.json",
                   "--knee-s": "30", "--edge-step-a": "0.2", "--current-bins": True}),
        refused=(({"--capacity-ah": "3000"}, "--capacity-ah"),
                 ({"--min-gain": "1.5"}, "--min-gain"),
                 ({"--choose-by": "median"}, "--choose-by"),
                 ({"--score": ["{cell_cal}"]}, "--score"),
                 ({"--budget": True}, "--budget runs no loop"),
                 ({"--knee-s": "30"}, "only with --budget"),
                 ({"--control-data": ["{cell_cal}"]}, "go together"),
                 ({"--control-data": ["{cell_cal}"], "--control-validate": ["{cell_val}"],
                   "--choose-by": "per-record"}, "--choose-by pooled"),
                 ({"--data": None}, "required: --data")),
    ),
    ("diagnose", "refit"): Row(
        base={"--split": "{repo}/config/splits/panasonic_18650pf.toml", "--out": "{out}/refit",
              "--jobs": "1", "--quiet": True},
        variants=({"--before": "{cell}", "--name": "cell", "--data-dir": "{out}",
                   "--fit-period-s": "2", "--max-steps": "1", "--tick-stride": "20",
                   "--config": "{et17}", "--min-gain": "0.05", "--choose-by": "per-record"},),
        refused=(({"--name": "a/b"}, "--name"), ({"--min-gain": "1.5"}, "--min-gain"),
                 ({"--choose-by": "median"}, "--choose-by"),
                 ({"--fit-period-s": "100"}, "--fit-period-s"),
                 ({"--max-steps": "0"}, "--max-steps")),
        not_run="the route needs a registered data set: tests/test_diagnose_refit.py runs it on "
                "a tiny one",
    ),
    ("diagnose", "thermal"): Row(
        base={"--data": "{heat_cal}", "--validate": "{heat_val}", "--config": "{et17}",
              "--json": "{out}/d.json", "--max-steps": "0", "--quiet": True},
        variants=({"--plots": "{out}/plots", "--min-gain": "0.2", "--max-steps": "1",
                   "--save-params": "{out}/motor.toml", "--swap": True},),
        refused=(({"--max-steps": "-1"}, "--max-steps"),),
    ),
    ("data", "convert"): Row(
        base={"files": ["{cell_mat}"], "--out": "{out}/csv"},
        refused=(({"files": ["{cell_cal}"]}, "ending in .mat"),),
    ),
    ("diagnose", "vehicle"): Row(
        base={"--data": ["{drive_cal}"], "--validate": ["{drive_val}"], "--mass-kg": "1500",
              "--json": "{out}/d.json", "--max-steps": "0", "--quiet": True},
        variants=({"--plots": "{out}/plots", "--min-gain": "0.2", "--max-steps": "1",
                   "--save-params": "{out}/v.json", "--score": ["{trip}"], "--swap": True},),
        refused=(({"--mass-kg": "0"}, "--mass-kg"),
                 ({"--score": ["{drive_val}"]}, "--score")),
    ),
    ("diagnose", "blind"): Row(
        base={"--out": "{out}/blind", "--fast": True, "--quiet": True},
        refused=(({"--data-dir": "{fixtures}"}, "panasonic-18650pf"),),
        skip={"--plots": NEEDS_DATA + " (tests/test_diagnose_blind.py runs it with --fast)"},
        not_run=NEEDS_DATA + " (tests/test_diagnose_blind.py runs --fast)",
    ),
}


# --- the parser, walked ----------------------------------------------------------------------


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
              ) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*path, name))
    if parser.get_default("_command") is not None:
        yield path, parser


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """Option key (the long option string, or the dest of a positional) -> action."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        key = max(action.option_strings, key=len) if action.option_strings else action.dest
        out[key] = action
    return out


PARSERS = dict(_commands(build_parser([])))
PATH_TYPES = (InputFile, InputDir, InputPath, OutputFile, OutputDir)


def _bad_kinds(action: argparse.Action) -> list[str]:
    t = action.type
    if isinstance(t, InputPath):
        return ["missing", "empty", "junk"]
    if isinstance(t, InputFile):
        return ["missing", "directory", "empty", "junk"] + (["suffix"] if t.suffixes else [])
    if isinstance(t, InputDir):
        return ["missing", "file"]
    if isinstance(t, OutputFile):
        return ["directory", "no_folder"] + (["suffix"] if t.suffixes else [])
    if isinstance(t, OutputDir):
        return ["file"]
    return []


#: Junk content would not be read before long work (an interpreter is run, not read).
NO_JUNK = {(("bench",), "--bench-python"), (("bench",), "--car-python"),
           (("report",), "--car-python")}

BAD_PATH_CASES = [
    pytest.param(path, key, kind, id=f"{' '.join(path)} {key} {kind}")
    for path, parser in PARSERS.items()
    for key, action in _options(parser).items()
    for kind in _bad_kinds(action)
    if not (kind == "junk" and (path, key) in NO_JUNK)
]


# --- running a command -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    folder = tmp_path_factory.mktemp("cli_fixtures")
    fx = build(folder)
    zenoh_config = folder / "zenoh.json5"
    zenoh_config.write_text("{}\n")
    import sys

    fx.update({"fixtures": str(folder), "repo": str(Path(__file__).resolve().parent.parent),
               "port": _free_port(), "zenoh_config": str(zenoh_config),
               "python": sys.executable})
    return fx


def _fill(value: str, fx: dict[str, str], out: Path) -> str:
    return value.format(out=out, **fx)


def _argv(path: tuple[str, ...], options: dict[str, Value], fx: dict[str, str],
          out: Path) -> list[str]:
    actions = _options(PARSERS[path])
    argv = list(path)
    positional = [k for k in actions if not actions[k].option_strings]
    for key in positional:
        value = options.get(key)
        if isinstance(value, str):
            argv.append(_fill(value, fx, out))
        elif isinstance(value, list):  # nargs="+": one word per value
            argv += [_fill(v, fx, out) for v in value]
    for key, value in options.items():
        if key in positional or value is None or value is False:
            continue
        if isinstance(value, list) and isinstance(actions[key], argparse._AppendAction):
            for v in value:  # a repeatable option: once per value
                argv += [key, _fill(v, fx, out)]
            continue
        argv.append(key)
        if isinstance(value, list):
            argv += [_fill(v, fx, out) for v in value]
        elif isinstance(value, str):
            argv.append(_fill(value, fx, out))
    return argv


def _tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.fixture
def run_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A fresh current folder; what `run` changes in the process (signals, logging) restored."""
    monkeypatch.chdir(tmp_path)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    quiet = os.environ.get("POWERCTL_QUIET")
    yield tmp_path
    for s, h in handlers.items():
        signal.signal(s, h)
    root.handlers[:] = saved[0]
    root.setLevel(saved[1])
    if quiet is None:
        os.environ.pop("POWERCTL_QUIET", None)
    else:
        os.environ["POWERCTL_QUIET"] = quiet


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    assert lines[0].isprintable(), repr(lines[0])
    return lines[0]


# --- the tests -------------------------------------------------------------------------------


def test_every_command_and_option_has_a_row() -> None:
    assert set(PARSERS) == set(ROWS), "add a row to ROWS for each new command"
    for path, parser in PARSERS.items():
        row = ROWS[path]
        named = set(row.base) | set(row.skip)
        for options in row.variants:
            named |= set(options)
        for options, _ in row.refused:
            named |= {k for k, v in options.items() if v is not None}
        shown = set(_options(parser))
        assert shown - named == set(), f"{' '.join(path)}: options without a row entry"
        assert named - shown == set(), f"{' '.join(path)}: row names options it does not have"


#: Option names (dest) and metavars that always mean a path.
PATH_DESTS = {"out", "json", "json_out", "config", "data", "validate", "plot", "plots", "record",
              "log", "params", "save_params", "ocv", "drive", "battery", "vehicle", "sim_config",
              "work_dir", "data_dir", "ekf_settings", "zenoh_config", "bench_python"}
PATH_METAVARS = {"FILE", "OUT", "CSV", "DIR", "PY"}


def test_every_path_argument_is_typed() -> None:
    """An argument named like a path (``--out``, ``--json FILE`` ...) is checked as one."""
    for path, parser in PARSERS.items():
        for key, action in _options(parser).items():
            if action.nargs == 0:
                continue  # a flag (e.g. monitor --json: print JSON)
            if action.dest in PATH_DESTS or action.metavar in PATH_METAVARS:
                assert isinstance(action.type, PATH_TYPES), (
                    f"{' '.join(path)} {key}: a path without a path type (controller.cli_contract)")


def _bad_value(kind: str, action: argparse.Action, folder: Path) -> str:
    t = action.type
    assert isinstance(t, PATH_TYPES)
    suffix = t.suffixes[0] if t.suffixes else ".dat"
    p = folder / "bad"
    p.mkdir(exist_ok=True)
    if kind == "missing":
        return str(p / f"absent{suffix}")
    if kind == "directory":
        (p / f"folder{suffix}").mkdir()
        return str(p / f"folder{suffix}")
    if kind == "empty":
        (p / f"empty{suffix}").write_bytes(b"")
        return str(p / f"empty{suffix}")
    if kind == "junk":
        (p / f"junk{suffix}").write_bytes(b"\x00\xff\x1b[2J junk \x80,\x01\n\x02;;\xfe\n")
        return str(p / f"junk{suffix}")
    if kind == "suffix":
        (p / "wrong.xyz").write_text("x\n")
        return str(p / "wrong.xyz")
    if kind == "no_folder":
        return str(p / "no" / "such" / f"out{suffix}")
    assert kind == "file"
    (p / "a_file.txt").write_text("x\n")
    return str(p / "a_file.txt")


@pytest.mark.parametrize(("path", "key", "kind"), BAD_PATH_CASES)
def test_bad_path_is_refused_with_one_line(path: tuple[str, ...], key: str, kind: str,
                                          fixtures: dict[str, str], run_folder: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    row = ROWS[path]
    action = _options(PARSERS[path])[key]
    options: dict[str, Value] = dict(row.base)
    for variant in row.variants:  # an option outside base: with the variant that has it
        if key in variant and key not in options:
            options.update(variant)
    bad = _bad_value(kind, action, run_folder)
    options[key] = [bad] if action.nargs in ("+", "*") else bad
    before = _tree(run_folder)
    code = main(_argv(path, options, fixtures, run_folder))
    line = _one_line_error(capsys)
    assert code == 2, line
    assert _tree(run_folder) == before, "a refused command left files behind"


def _cases() -> Iterator[object]:
    for path, row in ROWS.items():
        if row.not_run is None:
            yield pytest.param(path, {}, id=f"{' '.join(path)} base")
            for n, variant in enumerate(row.variants):
                yield pytest.param(path, variant, id=f"{' '.join(path)} options {n + 1}")


@pytest.mark.parametrize(("path", "extra"), list(_cases()))
def test_valid_invocation_runs(path: tuple[str, ...], extra: dict[str, Value],
                               fixtures: dict[str, str], run_folder: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    row = ROWS[path]
    options = {**row.base, **extra}
    code = main(_argv(path, options, fixtures, run_folder))
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err, captured.err
    assert code == row.exit_code, captured.err
    for key, value in options.items():  # every result file asked for is there
        action = _options(PARSERS[path])[key]
        if isinstance(action.type, OutputFile) and isinstance(value, str):
            assert Path(_fill(value, fixtures, run_folder)).exists(), key
    leftovers = [p for p in run_folder.rglob("*.partial*")]
    assert leftovers == [], "temporary files left behind"


def _refusals() -> Iterator[object]:
    for path, row in ROWS.items():
        for n, (options, fragment) in enumerate(row.refused):
            yield pytest.param(path, options, fragment, id=f"{' '.join(path)} refused {n + 1}")


@pytest.mark.parametrize(("path", "override", "fragment"), list(_refusals()))
def test_bad_value_is_refused_with_one_line(path: tuple[str, ...], override: dict[str, Value],
                                           fragment: str, fixtures: dict[str, str],
                                           run_folder: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    options = {**ROWS[path].base, **override}
    before = _tree(run_folder)
    code = main(_argv(path, options, fixtures, run_folder))
    line = _one_line_error(capsys)
    assert code == 2, line
    assert fragment in line
    assert _tree(run_folder) == before, "a refused command left files behind"


def test_a_group_without_subcommand_lists_its_own(capsys: pytest.CaptureFixture[str]) -> None:
    for group in {path[0] for path in PARSERS if len(path) > 1}:
        assert main([group]) == 2
        err = capsys.readouterr().err
        subs = {path[1] for path in PARSERS if path[0] == group}
        assert all(s in err for s in subs), err
        assert "check-config" not in err  # not the top-level list


def test_help_speaks_to_users(capsys: pytest.CaptureFixture[str]) -> None:
    """No internal references in any help text: papers by author and year."""
    texts = [build_parser([]).format_help()]
    texts += [p.format_help() for p in PARSERS.values()]
    repo = str(Path(__file__).resolve().parent.parent)
    for text in texts:
        assert repo not in text, "a machine path in a help text"
        low = text.lower()
        for jargon in ("seed 00", "issue ", "contract", "acceptance check"):
            assert jargon not in low, (jargon, text[:200])
