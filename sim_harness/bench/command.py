"""``powerctl bench [--json OUT] [--quick]``: the benchmark suite (figures printed, no asserts)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from controller.cli_contract import InputFile, OutputDir, OutputFile, write_text_atomic
from controller.commands import Command
from sim_harness.bench.suite import SECTIONS as _SECTIONS  # light: no section's dependencies
from sim_harness.progress import add_quiet_option, note, set_quiet

_REPO = Path(__file__).resolve().parents[2]


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=str(_REPO / "config" / "et17.toml"),
                   type=InputFile(".toml", what="vehicle config"),
                   help="vehicle config (TOML); default: the repository's config/et17.toml")
    p.add_argument("--json", metavar="OUT", type=OutputFile(".json"),
                   help="write the full record as JSON to OUT")
    p.add_argument("--quick", action="store_true",
                   help="shorter runs (a few minutes): fewer repeats, one simulator run, the"
                        " first 5 min of the replay log, 5 s of loop lateness")
    p.add_argument("--work-dir", default="out/bench", type=OutputDir(what="work directory"),
                   help="where the simulator's runs and the cached synthetic log go"
                        " (default: out/bench)")
    p.add_argument("--skip", action="append", default=[], choices=_SECTIONS, metavar="SECTION",
                   help=f"leave a section out (repeatable): {', '.join(_SECTIONS)}")
    p.add_argument("--bench-python", metavar="PY", type=InputFile(what="Python interpreter"),
                   help="interpreter with PyBaMM for the ECM comparison (default:"
                        " .venv-bench/bin/python of the repository)")
    p.add_argument("--profile", action="store_true",
                   help="also profile the control step (cProfile) and print the hot spots")
    add_quiet_option(p, also="no section start/end lines")


def _run(args: argparse.Namespace) -> int:
    from controller.config.loader import load_settings
    from sim_harness.bench.suite import run_suite, table_lines

    set_quiet(args.quiet)
    config = Path(args.config)
    load_settings(config)  # a bad config is refused now, not after minutes of benchmarks
    progress = note

    result = run_suite(str(config), quick=args.quick, work_dir=Path(args.work_dir),
                       skip=tuple(args.skip), bench_python=args.bench_python,
                       with_profile=args.profile, progress=progress)
    result["command"] = "powerctl bench " + " ".join(sys.argv[2:])
    for line in table_lines(result):
        print(line)
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=2, default=str) + "\n")
        print(f"written: {args.json}")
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
