"""``powerctl validate battery``: open-loop and EKF accuracy of a parameter file on measured data.

    powerctl validate battery --params config/cells/panasonic_18650pf_2rc.json \
        --data FILE.mat|FILE.csv ... [--json OUT]
    powerctl validate battery --params P --drive-cycles [--temperatures 25 -10] [--json OUT]
    powerctl validate battery --params P --drive-cycles --split config/splits/X.toml [--roles score]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from controller.cli_contract import (
    InputDir,
    InputFile,
    OutputFile,
    positive_int,
    write_text_atomic,
)
from controller.commands import Command
from controller.errors import InputError
from sim_harness.progress import add_quiet_option, set_quiet

_EKF_HELP = {
    "soc_process_noise": "SoC random-walk density [1/√s] (default 1e-6)",
    "rc_process_noise_v": "RC-voltage random-walk density [V/√s] (default 1e-4)",
    "voltage_noise_v": "terminal-voltage σ [V] (default 0.02)",
    "initial_soc_sigma": "initial SoC σ [fraction] (default 0.2)",
    "initial_rc_sigma_v": "initial RC-voltage σ [V] (default 0.02)",
    "model_error_noise_scale": "factor c on the cell file's model-error term in the measurement "
    "noise, R = σ_v² + (c·σ_model)² (default 0: off)",
    "model_error_bias_tau_s": "correlation time [s] of a Gauss–Markov model-error bias state "
    "whose σ is the cell file's model-error term (default 0: no bias state)",
    "initial_slow_sigma_v": "σ [V] of the open-loop (slow) branches' voltage at each EKF start, "
    "carried as a consider state (default 0: they start at 0 V, known)",
    "measurement_interval_s": "fuse one voltage sample per this interval [s] (default 0: "
    "every sample)",
}


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", required=True,
                        type=InputFile(".json", what="cell parameter file"),
                        help="cell parameter file (JSON)")
    parser.add_argument(
        "--data", nargs="+", default=[], metavar="FILE",
        type=InputFile(".mat", ".csv", what="cell record"),
        help="Panasonic .mat or generic CSV files"
    )
    parser.add_argument(
        "--drive-cycles",
        action="store_true",
        help="add every registered Panasonic drive cycle at a held ambient temperature",
    )
    parser.add_argument(
        "--temperatures",
        type=float,
        nargs="+",
        default=None,
        metavar="T",
        help="with --drive-cycles: only these ambient temperatures (°C)",
    )
    parser.add_argument(
        "--split",
        default=None,
        metavar="FILE",
        type=InputFile(".toml", what="split file"),
        help="with --drive-cycles: only the records of --roles in this declared split "
        "(e.g. config/splits/panasonic_18650pf.toml)",
    )
    parser.add_argument(
        "--roles",
        nargs="+",
        default=["score"],
        choices=["fit", "choose", "score"],
        help="with --split: the roles whose records are validated (default: score)",
    )
    parser.add_argument("--data-dir", default=None, type=InputDir(what="data folder"),
                        help="data folder for the registry")
    parser.add_argument("--json", default=None, metavar="OUT", type=OutputFile(".json"),
                        help="write the figures as JSON")
    parser.add_argument("--no-ekf", action="store_true", help="open loop only")
    parser.add_argument(
        "--no-measurement-chain",
        action="store_true",
        help="use the records as logged, without the tester's current-to-voltage skew stored "
        "in the parameter file (provenance.measurement_chain)",
    )
    parser.add_argument(
        "--seed-slow-branches",
        action="store_true",
        help="diagnostic: start the EKF's open-loop (slow) RC branches at the open-loop model's "
        "voltage at the start sample instead of 0 V (what a restart does not know)",
    )
    parser.add_argument(
        "--fit-start-state",
        action="store_true",
        help="diagnostic: fit each record's open-loop start state (start SoC, slow branches' "
        "voltage) on the record itself and print how much of its error that explains",
    )
    parser.add_argument("--jobs", type=positive_int, default=2,
                        help="parallel worker processes (2)")
    parser.add_argument(
        "--initial-soc",
        type=float,
        default=None,
        help="initial SoC of records without a soc column (default: 1.0 for Panasonic .mat "
        "files, which start at full charge; for a CSV the OCV at its first, resting voltage)",
    )
    parser.add_argument(
        "--settle-s",
        type=float,
        default=120.0,
        help="SoC errors are counted from this long after each EKF start (120 s)",
    )
    parser.add_argument(
        "--ekf-settings",
        default=None,
        metavar="FILE",
        type=InputFile(".toml", ".json", what="EKF settings file"),
        help="TOML/JSON with the EKF keys (e.g. config/et17.toml, its [ekf] table)",
    )
    add_quiet_option(parser)
    for key, text in _EKF_HELP.items():
        parser.add_argument("--" + key.replace("_", "-"), type=float, default=None, help=text)


def _collect_files(args: argparse.Namespace) -> tuple[list[Path], Any]:
    """The files to validate (``--data`` and, with ``--drive-cycles``, the registered cycles
    at the chosen ambients) and the data registry (None without one)."""
    from sim_harness.datasets.registry import (
        default_data_dir,
        load_registry,
        validation_drive_cycles,
    )

    registry = None
    if args.data_dir is not None or default_data_dir() is not None:
        try:
            registry = load_registry(args.data_dir)
        except InputError:
            if args.drive_cycles or args.data_dir is not None:
                raise
    files = [Path(f) for f in args.data]
    if args.temperatures is not None and not args.drive_cycles:
        raise InputError("--temperatures selects among the drive cycles: give it with"
                         " --drive-cycles")
    if args.drive_cycles:
        if registry is None:
            raise InputError("--drive-cycles needs the data registry (--data-dir or POWERCTL_DATA)")
        cycles = validation_drive_cycles(registry, args.temperatures)
        if not cycles and args.temperatures is not None:
            held = sorted({e.ambient_c for e in validation_drive_cycles(registry)
                           if e.ambient_c is not None})
            raise InputError(
                "--temperatures " + " ".join(f"{t:g}" for t in args.temperatures)
                + ": no registered drive cycle at that ambient; available (°C): "
                + (", ".join(f"{t:g}" for t in held) or "none"))
        if args.split is not None:
            cycles = _in_split(args.split, args.roles, registry, cycles)
        files += [registry.path_of(e) for e in cycles]
    elif args.split is not None:
        raise InputError("--split selects among the drive cycles: give it with --drive-cycles")
    if not files:
        raise InputError("nothing to validate: give --data FILE... or --drive-cycles")
    for f in files:
        if not f.is_file():
            raise InputError(f"data file not found: {f}")
    return files, registry


def _in_split(path: str, roles: list[str], registry: Any, cycles: list[Any]) -> list[Any]:
    """The drive cycles of ``cycles`` that the split file gives one of ``roles``."""
    from sim_harness.datasets.split import load_split, resolve

    resolved = resolve(load_split(path), registry)
    chosen = {(e.dataset, e.path) for role in roles for e in resolved.records[role]}
    kept = [e for e in cycles if (e.dataset, e.path) in chosen]
    if not kept:
        raise InputError(f"--split {path}: no drive cycle of role {'/'.join(roles)} among the"
                         " selected ones (check --temperatures)")
    return kept


def _fmt(value: Any, width: int, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-".rjust(width)
    return f"{value:{width}.{digits}f}"


def _run(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.measurement import chain_of
    from sim_harness.validate.battery_files import mark_seen, summarize, validate_files
    from sim_harness.validate.runner import ValidationOptions
    from sim_harness.validate.settings import make_settings

    params = load_cell_parameters(args.params)
    chain_of(params.provenance)  # a malformed measurement chain fails here, once
    if args.initial_soc is not None and not 0.0 <= args.initial_soc <= 1.0:
        raise InputError(f"--initial-soc must be a fraction 0..1, got {args.initial_soc}")
    if not args.settle_s >= 0.0:
        raise InputError(f"--settle-s {args.settle_s}: expected seconds >= 0")
    set_quiet(args.quiet)
    settings = make_settings(args.ekf_settings, {k: getattr(args, k) for k in _EKF_HELP})
    files, registry = _collect_files(args)
    options = ValidationOptions(
        settle_s=args.settle_s,
        initial_soc=args.initial_soc,
        run_ekf=not args.no_ekf,
        measurement_chain=not args.no_measurement_chain,
        seed_slow_branches=args.seed_slow_branches,
        fit_start_state=args.fit_start_state,
    )
    data_dir = None if registry is None else registry.root
    t0 = time.perf_counter()
    rows = validate_files(args.params, files, settings, options, data_dir, args.jobs)
    elapsed = time.perf_counter() - t0
    mark_seen(rows, params.provenance)
    nominal = params.nominal_voltage_v or 0.5 * (params.voltage_min_v + params.voltage_max_v)
    _print_table(rows, nominal)
    if options.fit_start_state:
        _print_start_states(rows)
    summary = summarize(rows, options.converge_window_s)
    if any(r["seen_by_fit"] for r in rows):
        print("seen: fit = the parameters were fitted on it, chose = the fit chose its effects on"
              " it (the file's provenance); the summary below is over the unseen records only")
    for s in summary:
        v = s["voltage_rmse_mv"]
        soc = s["soc_rmse_pct"]
        seen = f" ({s['n_seen_by_fit']} seen by the fit left out)" if s["n_seen_by_fit"] else ""
        not_evaluable = (f", not evaluable: {s['n_not_evaluable']}" if s["n_not_evaluable"]
                         else "")
        print(
            f"{s['temperature_c']:6.1f} °C  n={s['n_files']} unseen{seen}  V RMSE mean "
            f"{_fmt(v['mean'], 5)} "
            f"median {_fmt(v['median'], 5)} max {_fmt(v['max'], 5)} mV  MAE mean "
            f"{_fmt(s['voltage_mae_pct_nominal']['mean'], 5, 3)} % of nominal  SoC RMSE mean "
            f"{_fmt(soc['mean'], 4, 2)} median {_fmt(soc['median'], 4, 2)} pts  "
            f"convergence median {_fmt(s['convergence_s']['median'], 5, 0)} s "
            f"(not converged: {'-' if s['n_not_converged'] is None else s['n_not_converged']}"
            f"{not_evaluable}; both mid starts within {options.converge_window_s:g} s: "
            f"{'-' if s['n_converged_in_window'] is None else s['n_converged_in_window']}; "
            f"|error| <= 2σ after mid starts {_fmt(s['mid_within_2sigma_pct']['mean'], 4, 0)} %,"
            f" within the window {_fmt(s['mid_within_2sigma_window_pct']['mean'], 4, 0)} %)"
        )
    print(
        f"{len(rows)} files in {elapsed:.1f} s; SoC errors from {options.settle_s:g} s after each "
        "EKF start (+20-point start at sample 0); convergence = |error| < 2 points from then on, "
        "EKF started mid-record under load 20 points high"
    )
    if args.json:
        out = {
            "files": [{k: v for k, v in r.items() if k != "_path"} for r in rows],
            "summary": summary,
            "params": str(args.params),
            "ekf_settings": asdict(settings),
            "protocol": {
                **asdict(options),
                "voltage_max_excludes": "samples next to a current step > step_c_rate x capacity",
                "evaluation_mask": "samples at V <= V_min + limit_margin_v and limit_guard_s after",
                "measurement_chain_applied": (
                    None
                    if not options.measurement_chain
                    else params.provenance.get("measurement_chain")
                ),
            },
            "seconds": round(elapsed, 1),
        }
        write_text_atomic(args.json, json.dumps(out, indent=1) + "\n")
    return 0


def _conv(row: dict[str, Any], value: Any) -> str:
    """A convergence time for the table: "n/e" when the record cannot show it."""
    return "n/e".rjust(6) if row.get("convergence_evaluable") is False else _fmt(value, 6, 0)


def _print_table(rows: list[dict[str, Any]], nominal_v: float) -> None:
    head = (
        f"{'file':44s} {'T°C':>5s} {'RMSE':>6s} {'MAE':>6s} {'max':>6s} {'mean':>6s} "
        f"{'MAE%':>6s} {'SoC':>5s} {'SoCmx':>5s} {'conv+':>6s} {'conv-':>6s} {'seen':>5s}"
    )
    print(
        head + "\n" + f"{'':44s} {'':5s} {'mV':>6s} {'mV':>6s} {'mV':>6s} {'mV':>6s} "
        f"{'nom':>6s} {'pts':>5s} {'pts':>5s} {'s':>6s} {'s':>6s}"
    )
    for r in rows:
        ex = r["extra"]
        mid_minus = ex["ekf"].get("mid_minus", {})
        print(
            f"{r['file'][:44]:44s} {r['temperature_c']:5.0f} {_fmt(r['voltage_rmse_mv'], 6)} "
            f"{_fmt(r['voltage_mae_mv'], 6)} {_fmt(r['voltage_max_mv'], 6, 0)} "
            f"{_fmt(ex['voltage_mean_error_mv'], 6)} {_fmt(ex['voltage_mae_pct_nominal'], 6, 3)} "
            f"{_fmt(r['soc_rmse_pct'], 5, 2)} {_fmt(r['soc_max_pct'], 5, 2)} "
            f"{_conv(r, r['convergence_s'])} {_conv(r, mid_minus.get('convergence_s'))} "
            f"{r.get('seen_as') or '-':>5s}"
        )
    _ = nominal_v


def _print_start_states(rows: list[dict[str, Any]]) -> None:
    """The start-state fits of each record (``--fit-start-state``)."""
    print("start state fitted on each record (an oracle: a restart knows neither): open-loop "
          "RMSE / mean error [mV] from the protocol's start, with the start SoC fitted, the slow "
          "branches' voltage fitted, both")
    for r in rows:
        fits = r["extra"].get("start_state")
        if fits is None:
            print(f"{r['file'][:44]:44s} no evaluated sample")
            continue
        cells = []
        for key in ("reference", "soc", "slow_branch", "both"):
            fit = fits[key]
            if fit is None:
                cells.append("no slow branch".rjust(30))
                continue
            state = ("" if key == "reference" else
                     f"{fit['soc0']:.4f}" if key == "soc" else
                     f"{fit['slow_branch_v0_mv']:+.1f} mV" if key == "slow_branch" else
                     f"{fit['soc0']:.4f}, {fit['slow_branch_v0_mv']:+.1f} mV")
            cells.append(f"{_fmt(fit['rmse_mv'], 5)} /{_fmt(fit['mean_mv'], 6)} "
                         f"{state:>17s}".rstrip())
        print(f"{r['file'][:44]:44s} " + " | ".join(cells))


VALIDATE_BATTERY = Command(
    help="validate a cell parameter file on measured records (open loop + EKF)",
    add_arguments=_add_arguments,
    run=_run,
    description=(
        "Run the cell model open loop (initial SoC known) and the SoC EKF (initial SoC wrong by "
        "+20 and -20 points, started at the beginning and mid-record under load) on each file; "
        "print voltage RMSE/MAE/max, SoC RMSE/max and convergence time, optionally as JSON."
    ),
)
