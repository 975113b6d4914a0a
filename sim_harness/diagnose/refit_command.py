"""``powerctl diagnose refit``: refit a cell file on a declared split and score it before/after.

    powerctl diagnose refit --split config/splits/panasonic_18650pf.toml --out DIR
        [--before CELL] [--name NAME] [--data-dir D] [--fit-period-s P] [--max-steps N]
        [--min-gain G] [--choose-by pooled|per-record]
        [--tick-stride N] [--jobs N] [--config CONFIG] [--quiet]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from controller.cli_contract import InputDir, InputFile, OutputDir, positive_float, positive_int
from controller.commands import Command
from controller.errors import InputError
from sim_harness.diagnose.core import CHOOSE_BY
from sim_harness.progress import add_quiet_option, set_quiet

_CELLS = Path(__file__).resolve().parents[2] / "config" / "cells"
_DEFAULT_BEFORE = _CELLS / "panasonic_18650pf_diagnosed.json"


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--split", required=True, type=InputFile(".toml", what="split file"),
                        help="the declared split (e.g. config/splits/panasonic_18650pf.toml)")
    parser.add_argument("--out", required=True, type=OutputDir(what="output folder"),
                        help="folder for every step's JSON, plots and the new cell file")
    parser.add_argument(
        "--before", default=str(_DEFAULT_BEFORE),
        type=InputFile(".json", what="cell parameter file"),
        help="the cell file scored as 'before' (default: the shipped "
        "config/cells/panasonic_18650pf_diagnosed.json)",
    )
    parser.add_argument("--name", default=None,
                        help="name of the new cell file (default: <dataset>_diagnosed)")
    parser.add_argument("--data-dir", default=None, type=InputDir(what="data folder"),
                        help="data folder for the registry")
    parser.add_argument("--fit-period-s", type=positive_float, default=0.2,
                        help="block means for the loop's fit [s] (0.2)")
    parser.add_argument("--max-steps", type=positive_int, default=5,
                        help="most effects the loop adds (5)")
    parser.add_argument("--min-gain", type=float, default=0.10,
                        help="fraction of the CHOOSE records' RMSE an effect must cut (0.10)")
    parser.add_argument("--choose-by", default="pooled", choices=CHOOSE_BY,
                        help="how the CHOOSE records' RMSE cut is measured: 'pooled' (the "
                        "default) or 'per-record' (the mean of each record's relative cut)")
    parser.add_argument("--tick-stride", type=positive_int, default=10,
                        help="validate limits: a window every N-th estimator tick (10: 1 s)")
    parser.add_argument("--jobs", type=positive_int, default=2,
                        help="parallel worker processes of the scoring commands (2)")
    parser.add_argument("--config", default=None, type=InputFile(".toml", what="vehicle config"),
                        help="vehicle config of validate limits (default: config/et17.toml)")
    add_quiet_option(parser)


def _run(args: argparse.Namespace) -> int:
    import re

    from controller.battery.params import load_cell_parameters
    from controller.config.loader import load_settings
    from sim_harness.datasets.registry import load_registry
    from sim_harness.datasets.split import load_split, resolve
    from sim_harness.diagnose.refit import RouteOptions, run_route

    set_quiet(args.quiet)
    split = load_split(args.split)
    load_cell_parameters(args.before)  # every input checked before the long work
    if args.config is not None:
        load_settings(args.config)
    name = args.name or split.dataset.replace("-", "_") + "_diagnosed"
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise InputError(f"--name {name!r}: expected letters, digits, '_', '.' or '-'")
    if not 0.0 <= args.min_gain < 1.0:
        raise InputError(f"--min-gain {args.min_gain}: expected a fraction 0 <= g < 1")
    if not args.fit_period_s <= 60.0:
        raise InputError(f"--fit-period-s {args.fit_period_s}: expected a period in seconds "
                         "(0 < P <= 60)")
    registry = load_registry(args.data_dir)
    resolved = resolve(split, registry)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = run_route(resolved, registry, out, Path(args.before), name, RouteOptions(
        fit_period_s=args.fit_period_s, max_steps=args.max_steps, min_gain=args.min_gain,
        choose_by=args.choose_by, tick_stride=args.tick_stride, jobs=args.jobs, config=args.config))
    print_comparison(result)
    print(f"wrote {out / (name + '.json')} and {out / 'refit.json'}")
    return 0


def _f(x: Any, width: int = 6, digits: int = 1) -> str:
    return "-".rjust(width) if x is None else f"{x:{width}.{digits}f}"


def print_comparison(result: dict[str, Any]) -> None:
    """One row per ambient and file (before / after) on the score records."""
    b, a = result["before"], result["after"]
    print(f"score records only (split {result['split']['file']}): before {b['params']} "
          f"(sha256 {b['sha256'][:12]}…), after {a['params']} (sha256 {a['sha256'][:12]}…)")
    head = (f"{'T °C':>5s} {'file':6s} {'n':>3s} {'OL mV':>6s} {'SoC %':>6s} {'rec':>5s} "
            f"{'low10':>6s}")
    horizons: list[str] = []
    for row in result["score"]:
        for side in ("before", "after"):
            if row[side] and "limits" in row[side]:
                horizons = list(row[side]["limits"])
                break
        if horizons:
            break
    head += "".join(f" {'opt' + h:>6s} {'cov' + h:>6s}" for h in horizons)
    print(head)
    for row in result["score"]:
        for side in ("before", "after"):
            fig = row[side]
            if fig is None:
                continue
            lim = fig.get("limits", {})
            ten = lim.get("10", {})
            line = (f"{row['temperature_c']:5.0f} {side:6s} {fig.get('n_files', 0):3d} "
                    f"{_f((fig.get('open_loop_rmse_mv') or {}).get('mean'))} "
                    f"{_f((fig.get('soc_rmse_pct') or {}).get('mean'), 6, 2)} "
                    f"{fig.get('n_recovered_within_budget', 0):2d}/{fig.get('n_files', 0):<2d} "
                    f"{_f(ten.get('low_soc_p99_abs_mv'))}")
            line += "".join(f" {_f(lim.get(h, {}).get('optimistic_window_pct'))}"
                            f" {_f(lim.get(h, {}).get('coverage_pct'))}" for h in horizons)
            print(line)
    print("OL: open-loop voltage RMSE mean; SoC: EKF SoC RMSE mean from a +20-point start; rec: "
          "restarts mid-record 20 points high below 2 points to the end within 300 s; low10: "
          "10 s p99 |error| at SoC < 0.2 [mV]; opt/cov: optimistic windows / coverage [%] per "
          "horizon [s]")


REFIT = Command(
    help="refit a cell file on a declared fit / choose / score split and score it before/after",
    add_arguments=_add_arguments,
    run=_run,
    description=(
        "Run the route on a declared split: the residual loop fits the split's base cell file on "
        "the FIT records and chooses its effects on the CHOOSE records (diagnose battery), the "
        "voltage margin is calibrated on the FIT records only (validate limits --calibrate-out), "
        "the new file gets the split and every record (name and sha256) in its provenance, and "
        "validate battery and validate limits score the file before (--before) and after on the "
        "SCORE records only. Writes every step's JSON, the new cell file and refit.json (the "
        "before/after figures per ambient) into --out; prints the table. See docs/limits.md."
    ),
)
