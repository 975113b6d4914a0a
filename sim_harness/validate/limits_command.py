"""``powerctl validate limits``: how far the published battery limits can be trusted on measured
cell records, and the calibration of the voltage margin's model-error term.

    powerctl validate limits --params CELL --data FILE... --json OUT [--config CONFIG]
        [--plots DIR] [--calibrate-out CELL_OUT] [--tick-stride N] [--jobs N]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from controller.cli_contract import (
    InputDir,
    InputFile,
    OutputDir,
    OutputFile,
    positive_int,
    write_text_atomic,
)
from controller.commands import Command
from controller.errors import InputError
from sim_harness.progress import add_quiet_option, set_quiet

_DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "et17.toml"


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", required=True,
                        type=InputFile(".json", what="cell parameter file"),
                        help="cell parameter file (JSON)")
    parser.add_argument(
        "--data", nargs="+", required=True, metavar="FILE",
        type=InputFile(".mat", ".csv", what="cell record"),
        help="Panasonic .mat or generic CSV cell records (as validate battery)",
    )
    parser.add_argument(
        "--config", default=str(_DEFAULT_CONFIG), type=InputFile(".toml", what="vehicle config"),
        help="vehicle config whose [limits] (horizons, soc_sigma_k, SoC window) and [ekf] "
        "settings are applied to a 1s1p pack of the cell (default: config/et17.toml)",
    )
    parser.add_argument("--json", required=True, metavar="OUT", type=OutputFile(".json"),
                        help="write the figures as JSON")
    parser.add_argument("--plots", default=None, metavar="DIR", type=OutputDir(),
                        help="write PNG plots here")
    parser.add_argument(
        "--calibrate-out", default=None, metavar="CELL_OUT",
        type=OutputFile(".json", what="cell parameter file"),
        help="calibrate the voltage margin's model-error term on these records and write the "
        "cell file with it to CELL_OUT (the figures are then those of the fitting records)",
    )
    parser.add_argument(
        "--tick-stride", type=positive_int, default=1,
        help="start a window at every N-th estimator tick (default 1: every tick)",
    )
    parser.add_argument("--data-dir", default=None, type=InputDir(what="data folder"),
                        help="data folder for the registry")
    parser.add_argument("--jobs", type=positive_int, default=2,
                        help="parallel worker processes (2)")
    parser.add_argument(
        "--no-measurement-chain", action="store_true",
        help="use the records as logged, without the tester's current-to-voltage skew stored "
        "in the parameter file",
    )
    parser.add_argument(
        "--initial-soc", type=float, default=None,
        help="initial SoC of records without a soc column (as validate battery)",
    )
    add_quiet_option(parser)


def _record_name(path: Path, registry: Any) -> str:
    """A data set's relative name of a record (never a machine path)."""
    entry = registry.lookup(path) if registry is not None else None
    return path.name if entry is None else f"{entry.dataset}/{entry.path}"


def _run(args: argparse.Namespace) -> int:
    from dataclasses import asdict, replace

    from controller.battery.params import load_cell_parameters, save_cell_parameters
    from controller.config.loader import load_settings
    from sim_harness.datasets.registry import default_data_dir, load_registry
    from sim_harness.validate.limits import LimitsOptions
    from sim_harness.validate.limits_files import record_windows_of, score_tables

    set_quiet(args.quiet)
    params = load_cell_parameters(args.params)
    settings = load_settings(args.config)
    if args.initial_soc is not None and not 0.0 <= args.initial_soc <= 1.0:
        raise InputError(f"--initial-soc must be a fraction 0..1, got {args.initial_soc}")
    k = settings.limits.soc_sigma_k
    if args.calibrate_out is not None and not k > 0.0:
        raise InputError(f"--calibrate-out needs limits.soc_sigma_k > 0 in {args.config}")
    files = [Path(f) for f in args.data]
    registry = None
    if args.data_dir is not None or default_data_dir() is not None:
        try:
            registry = load_registry(args.data_dir)
        except InputError:
            if args.data_dir is not None:
                raise
    options = LimitsOptions(
        tick_stride=args.tick_stride,
        measurement_chain=not args.no_measurement_chain,
        initial_soc=args.initial_soc,
    )
    data_dir = None if registry is None else registry.root
    t0 = time.perf_counter()
    records = record_windows_of(args.params, args.config, files, options, data_dir, args.jobs)
    names = {id(r): _record_name(f, registry) for r, f in zip(records, files, strict=True)}
    horizons = [float(h) for h in settings.limits.horizons_s]
    if args.calibrate_out is not None:
        from sim_harness.validate.limits_calibrate import calibrate

        term, bands = calibrate(
            records, horizons, k,
            provenance={
                "calibration_records": [
                    {"name": names[id(r)], "sha256": r.sha256} for r in records
                ],
                "config": Path(args.config).name,
                "tick_stride": args.tick_stride,
                "base_params": Path(args.params).name,
            },
        )
        params = replace(params, voltage_margin=term)
        save_cell_parameters(params, args.calibrate_out)
        # The figures below are those of the fitting records under the new margin.
        records = [_rescored(params, settings, r) for r in records]
        print(f"wrote {args.calibrate_out}: {term.describe()}")
    elapsed = time.perf_counter() - t0
    rows, summary = score_tables(records, horizons, k, options.low_soc)
    _print(rows, summary)
    out: dict[str, Any] = {
        "files": rows,
        "summary": summary,
        "params": Path(args.params).name if args.calibrate_out is None else Path(
            args.calibrate_out).name,
        "config": Path(args.config).name,
        "k": k,
        "protocol": asdict(options),
        "seconds": round(elapsed, 1),
    }
    if args.calibrate_out is not None:
        out["calibration_bands"] = bands
    if args.plots:
        from sim_harness.validate.limits_plots import limits_plots

        out["plots"] = [Path(p).name for p in limits_plots(records, summary, Path(args.plots))]
    write_text_atomic(args.json, json.dumps(out, indent=1) + "\n")
    return 0


def _rescored(params: Any, settings: Any, record: Any) -> Any:
    """The record's windows with the margin of ``params`` (the windows' errors do not change; the
    discharge limits, which would need the estimator's states again, are dropped: NaN)."""
    import numpy as np

    from controller.limits.battery_limits import BatteryHorizonSolver, margin_v

    k = settings.limits.soc_sigma_k
    solver = BatteryHorizonSolver(params)
    for h, w in record.horizons.items():
        w["margin_v"] = np.array([
            margin_v(shift, k, solver.model_sigma_v(soc, temp, h, i))
            for shift, soc, temp, i in zip(w["ocv_shift_v"], w["soc_est"], w["temp_c"],
                                           w["current_a"], strict=True)
        ])
        w["cc_margin_v"] = np.where(w["const"] > 0.5, w["margin_v"], np.nan)
        w["discharge_limit_a"] = np.full_like(w["margin_v"], np.nan)
    return record


def _fmt(x: Any, width: int) -> str:
    return "-".rjust(width) if x is None else f"{x:{width}.1f}"


def _print(rows: list[dict[str, Any]], summary: list[dict[str, Any]]) -> None:
    print(f"{'file / temperature':44s} {'H s':>4s} {'RMSE':>6s} {'p99':>6s} {'lowSoC':>6s} "
          f"{'optim%':>6s} {'cover%':>6s} {'nom%':>5s} {'n':>7s} {'cc n':>6s} {'cc cov':>6s}")
    for label, items in (("", rows), ("pooled ", summary)):
        for r in items:
            name = f"{label}{r.get('file', '')} {r['temperature_c']:g} °C".strip()
            for h, s in r["horizons"].items():
                cc = s["constant_current"]
                print(
                    f"{name[:44]:44s} {h:>4s} {_fmt(s['rmse_mv'], 6)} {_fmt(s['p99_abs_mv'], 6)} "
                    f"{_fmt(s['low_soc_p99_abs_mv'], 6)} {_fmt(s['optimistic_window_pct'], 6)} "
                    f"{_fmt(s['coverage_pct'], 6)} {s['nominal_coverage_pct']:5.1f} "
                    f"{s['n_windows']:7d} {cc['n_windows']:6d} {_fmt(cc['coverage_pct'], 6)}"
                )


VALIDATE_LIMITS = Command(
    help="score the battery limits' voltage prediction and margin on measured records",
    add_arguments=_add_arguments,
    run=_run,
    description=(
        "Run each record through the controller's battery estimator (1s1p pack of the cell file, "
        "the config's limit and EKF settings; started 20 SoC points off and again mid-record) "
        "and, at every estimator tick and configured horizon, score (a) the model stepped open "
        "loop under the measured current and (b) the limit solver's constant-current prediction "
        "(windows whose current stays within ±10 % of its mean) against the measured voltage: "
        "RMSE, p99, low-SoC p99, optimistic windows and the coverage of the margin k·σ_V. "
        "--calibrate-out fits the margin's model-error term on the given records. "
        "Units: mV, %."
    ),
)
