"""``powerctl bench [--json OUT] [--quick]``: the benchmark suite (figures printed, no asserts)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from controller.commands import Command
from controller.errors import InputError

_REPO = Path(__file__).resolve().parents[2]
# The section names (kept here so that --help does not import the suite's dependencies).
_SECTIONS = ("control_step", "control_step_real_trace", "limits", "ekf", "thermal", "ecm",
             "closed_loop", "replay", "lateness", "zenoh")


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=str(_REPO / "config" / "et17.toml"),
                   help="vehicle config (TOML); default: the repository's config/et17.toml")
    p.add_argument("--json", metavar="OUT", help="write the full record as JSON to OUT")
    p.add_argument("--quick", action="store_true",
                   help="shorter runs (a few minutes): fewer repeats, one simulator run, the"
                        " first 5 min of the replay log, 5 s of loop lateness")
    p.add_argument("--work-dir", default="out/bench",
                   help="where the simulator's runs and the cached synthetic log go"
                        " (default: out/bench)")
    p.add_argument("--skip", action="append", default=[], choices=_SECTIONS, metavar="SECTION",
                   help=f"leave a section out (repeatable): {', '.join(_SECTIONS)}")
    p.add_argument("--bench-python", metavar="PY",
                   help="interpreter with PyBaMM for the ECM comparison (default:"
                        " .venv-bench/bin/python of the repository)")
    p.add_argument("--profile", action="store_true",
                   help="also profile the control step (cProfile) and print the hot spots")


def _run(args: argparse.Namespace) -> int:
    from sim_harness.bench.suite import run_suite, table_lines

    config = Path(args.config)
    if not config.is_file():
        raise InputError(f"--config {config}: file not found (expected a vehicle TOML config)")
    if args.json:
        out = Path(args.json)
        if out.exists() and out.is_dir():
            raise InputError(f"--json {out}: is a directory (expected a file path)")

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    result = run_suite(str(config), quick=args.quick, work_dir=Path(args.work_dir),
                       skip=tuple(args.skip), bench_python=args.bench_python,
                       with_profile=args.profile, progress=progress)
    result["command"] = "powerctl bench " + " ".join(sys.argv[2:])
    for line in table_lines(result):
        print(line)
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2, default=str) + "\n")
        print(f"written: {out}")
    return 0


COMMAND = Command(
    help="benchmark the control step, models, replay and simulation on this machine",
    description=(
        "Time the control step (per stage) against the cantools decode floor, the EKF against"
        " filterpy, the ECM against PyBaMM's Thevenin model (from the .venv-bench venv), one limit"
        " computation, the thermal step, replay and closed-loop simulation throughput, and the"
        " loop's lateness at its rate, and the zenoh CAN interface against raw Zenoh and"
        " python-can's udp_multicast (round trip, delivered throughput, loss). Each figure is"
        " median, p99 and max over repeated runs,"
        " with the machine, its load average and the versions recorded. Figures are reported,"
        " never asserted (tests/test_perf_budgets.py holds the regression bounds)."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
