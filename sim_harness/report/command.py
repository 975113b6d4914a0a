"""``powerctl report [--out DIR] [--only SECTION ...] [--jobs N] [--quick] [-q]``: rerun the
validations and write them as Markdown reports with their figures."""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from controller.cli_contract import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    InputDir,
    InputFile,
    OutputDir,
    one_line,
    positive_int,
)
from controller.commands import Command
from controller.errors import InputError
from sim_harness.progress import items, set_quiet
from sim_harness.report.sections import SECTIONS

DEFAULT_OUT = "docs/reports"


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default=DEFAULT_OUT, type=OutputDir(what="report folder"),
                   help=f"folder of the reports (default: {DEFAULT_OUT}); each section writes"
                        " SECTION.md and its figures under SECTION/")
    p.add_argument("--only", nargs="+", choices=list(SECTIONS), metavar="SECTION",
                   help=f"only these sections: {', '.join(SECTIONS)} (default: all)")
    p.add_argument("--jobs", type=positive_int, default=2,
                   help="worker processes of the sections that validate many files (2)")
    p.add_argument("--quick", action="store_true",
                   help="short records and few cases (a check that every section runs; the"
                        " figures are not those of the full reports)")
    p.add_argument("--data-dir", default=None, type=InputDir(what="data folder"),
                   help="folder of the measured data sets (default: POWERCTL_DATA, else"
                        " ../shared/data beside the repository)")
    p.add_argument("--car-python", metavar="PY", default=None,
                   type=InputFile(what="Python interpreter"),
                   help="performance: measure the start-up in this interpreter, a car-like"
                        " install (`pip install .`, no extras; `make report` makes .venv-car)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bars and no per-section lines")


def regenerate_command(out: str, name: str, quick: bool) -> str:
    """The command line that rewrites one section (no machine paths: an absolute --out is DIR)."""
    shown = out if not Path(out).is_absolute() else "DIR"
    return f"powerctl report --out {shown} --only {name}" + (" --quick" if quick else "")


def run_sections(out: Path, names: list[str], quick: bool, jobs: int,
                 data_dir: Path | None, out_text: str,
                 car_python: str | None = None) -> dict[str, str | None]:
    """Run and publish each section; returns name -> None (written) or why it did not run."""
    from sim_harness.report.context import ReportContext
    from sim_harness.report.publish import publish, staged

    out.mkdir(parents=True, exist_ok=True)
    status: dict[str, str | None] = {}
    with items(len(names), desc="report", unit=" section") as done:
        for name in names:
            section = SECTIONS[name]
            t0 = time.perf_counter()
            with staged(out, name) as stage, tempfile.TemporaryDirectory(
                    prefix=f"powerctl-report-{name}-") as scratch:
                ctx = ReportContext(name=name, title=section.title,
                                    command=regenerate_command(out_text, name, quick),
                                    figures=stage, scratch=Path(scratch), quick=quick, jobs=jobs,
                                    data_dir=data_dir, car_python=car_python)
                try:
                    section.load()(ctx)
                except InputError as exc:  # the data are absent or unreadable: say so
                    ctx.missing = one_line(exc)
                publish(out, name, ctx.markdown(), stage)
            status[name] = ctx.missing
            if ctx.missing is None:
                done(f"report: {name}.md written ({len(ctx.figure_files)} figures) in"
                     f" {time.perf_counter() - t0:.0f} s")
            else:
                done("")
    return status


def _run(args: argparse.Namespace) -> int:
    from sim_harness.datasets.registry import default_data_dir

    set_quiet(args.quiet)
    names = list(dict.fromkeys(args.only or SECTIONS))
    data_dir = Path(args.data_dir) if args.data_dir else default_data_dir()
    t0 = time.perf_counter()
    status = run_sections(Path(args.out), names, args.quick, args.jobs, data_dir, args.out,
                          args.car_python)
    for name, why in status.items():
        if why is not None:
            print(f"powerctl report: {name}: not run — {why}", file=sys.stderr)
    written = [n for n, why in status.items() if why is None]
    if not args.quiet:
        print(f"{len(written)} of {len(names)} reports written to {args.out}"
              f" in {time.perf_counter() - t0:.0f} s" + (f": {', '.join(written)}" if written
                                                         else ""))
    return EXIT_OK if written else EXIT_BAD_INPUT


REPORT = Command(
    help="rerun the validations and write them as Markdown reports with figures",
    description=(
        "Rerun what each report shows — battery (validate battery on the Panasonic drive"
        " cycles), limits (validate limits), vehicle (validate vehicle on the BMW i3 trips),"
        " thermal (the motor tooth network check and calibration), diagnose (the residual loop's"
        " synthetic and real-data blind cases), performance (powerctl bench) — and write"
        " DIR/SECTION.md with its figures under DIR/SECTION/. Each report states the command that"
        " regenerates it, the machine and the data sets it read (relative name and sha256). A"
        " section whose data are absent says so in its file and on one line; exit 2 only if no"
        " section could run. A report is replaced only once its section has finished."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
