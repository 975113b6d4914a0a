"""``powerctl diagnose battery|thermal|vehicle``: the residual loop (docs/diagnose.md).

Usage::

    powerctl diagnose battery --data CAL.csv [CAL2.csv ...] --validate VAL.csv [VAL2.csv ...]
        --ocv OCV.csv --capacity-ah Q [--params P] [--initial-soc S0] --json OUT.json
        [--plots DIR] [--save-params FINAL.json] [--score SCORE.csv ...]
        [--choose-by pooled|per-record]
    powerctl diagnose battery --budget --params P --validate VAL.mat|VAL.csv [...]
        [--knee-s 60] [--edge-step-a 0.5] [--current-bins] [--json OUT.json]
    powerctl diagnose thermal --data CAL.csv --validate VAL.csv --config config/et17.toml
        --json OUT.json [--plots DIR]
    powerctl diagnose vehicle --data CAL.csv --validate VAL.csv --mass-kg M --json OUT.json
        [--plots DIR] [--score SCORE.csv ...]
    powerctl diagnose blind --out DIR [--data-dir D] [--fast] [--plots DIR]

OUT.json: ``{"model", "baseline": {"rmse", "mae", "max", "unit"}, "steps": [{"effect",
"evidence", "rmse_before", "rmse_after", "params"}], "final": {...}, "unexplained"}``, all scores on
the validation data; with ``--score`` also ``"score": {"baseline", "final"}`` on records never
fitted on nor used to choose. ``--budget`` runs no loop: it splits the open-loop error of ``P``
on each ``--validate`` record into its parts (:mod:`sim_harness.diagnose.budget`) and prints the
tables (OUT.json: ``{"params", "knee_s", "edge_step_a", "cycles", ["current_bins"]}``). Bad
input → one line, exit code 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from controller.cli_contract import InputDir, InputFile, OutputDir, OutputFile, write_text_atomic
from controller.commands import Command
from controller.errors import InputError
from sim_harness.diagnose.core import CHOOSE_BY, MIN_GAIN_BATTERY
from sim_harness.progress import add_quiet_option, note, set_quiet

#: The description shown by ``--help``: what the loop does and what it writes.
DESCRIPTION = (
    "Fit the model on the calibration data, look at its residual on the validation data, try the"
    " physical effects the model lacks one by one (kept only if they cut the validation RMSE by"
    " --min-gain), and report the error before and after each step. OUT.json holds the baseline,"
    " every step (effect, evidence, RMSE before/after, fitted values), the final model and what"
    " stays unexplained; --plots writes the residual plots; --save-params the final parameter"
    " file. See docs/diagnose.md."
)


def _common(parser: argparse.ArgumentParser, many: bool = False,
            suffixes: tuple[str, ...] = (".csv",), files: str = "CSVs",
            loop_required: bool = True) -> None:
    """The options every residual loop takes; ``loop_required=False`` leaves --data and --json
    to the command's own check (battery: not needed with --budget)."""
    record = InputFile(*suffixes, what="record")
    needed = "" if loop_required else "; required by the loop"
    if many:
        parser.add_argument("--data", required=loop_required, nargs="+", type=record,
                            help=f"calibration {files} (the fit uses them{needed})")
        parser.add_argument("--validate", required=True, nargs="+", type=record,
                            help=f"validation {files} (every candidate effect is scored on "
                            "them: the loop chooses on them)")
    else:
        parser.add_argument("--data", required=True, type=record,
                            help="calibration CSV (the fit uses it)")
        parser.add_argument("--validate", required=True, type=record,
                            help="validation CSV (every candidate effect is scored on it: the loop "
                        "chooses on it)")
    parser.add_argument("--json", required=loop_required, type=OutputFile(".json"),
                        help=f"OUT.json to write{' (required by the loop)' if needed else ''}")
    parser.add_argument("--plots", default=None, type=OutputDir(what="plot folder"),
                        help="folder for PNG residual plots (created)")
    parser.add_argument("--min-gain", type=float, default=None,
                        help="fraction of validation RMSE a candidate must cut, beside the"
                        " significance test (default: battery 0.02, thermal and vehicle 0.10)")
    parser.add_argument("--max-steps", type=int, default=None, help="most effects added (3)")
    parser.add_argument("--swap", action="store_true",
                        help="after the greedy loop, refit each step but the last with each of "
                        "the best other candidates of its round in its place and keep a swap "
                        "that lowers the validation error significantly (costs a few fits)")
    add_quiet_option(parser, also="print only the table")


#: ``diagnose battery`` options of the residual loop (required: the first four) and of --budget.
_LOOP_REQUIRED = ("data", "ocv", "capacity_ah", "json")
_LOOP_ONLY = ("data", "ocv", "capacity_ah", "save_params", "initial_soc", "score", "plots",
              "min_gain", "max_steps", "choose_by", "swap", "control_data", "control_validate")
_BUDGET_ONLY = ("knee_s", "edge_step_a", "current_bins")


def _battery_args(parser: argparse.ArgumentParser) -> None:
    _common(parser, many=True, suffixes=(".csv", ".mat"),
            files="cell records (generic CSV or Panasonic .mat)", loop_required=False)
    parser.add_argument("--ocv", default=None, type=InputFile(".csv", what="OCV table"),
                        help="OCV CSV: soc (0..1), ocv_v (required by the loop)")
    parser.add_argument("--capacity-ah", type=float, default=None,
                        help="cell capacity [Ah] (required by the loop)")
    parser.add_argument("--params", default=None,
                        type=InputFile(".json", what="cell parameter file"),
                        help="baseline cell parameter file (default: a 1RC fitted on the "
                        "calibration records, --data); with --budget the file whose error is "
                        "budgeted")
    parser.add_argument("--save-params", default=None,
                        type=OutputFile(".json", what="cell parameter file"),
                        help="write the final cell parameter file (controller format) here")
    parser.add_argument("--initial-soc", type=float, default=None,
                        help="known start SoC (0..1) of every record, e.g. 1.0 after a full "
                        "charge (default: estimated per record)")
    parser.add_argument("--fit-period-s", type=float, default=1.0,
                        help="block-average faster records to this period before fitting [s] "
                        "(default 1; smaller keeps current peaks for nonlinear effects, slower)")
    parser.add_argument("--choose-by", default=None, choices=CHOOSE_BY,
                        help="how a candidate's validation RMSE cut is measured: 'pooled' (all "
                        "--validate records as one, the default) or 'per-record' (the mean of "
                        "each record's relative cut, so every record counts equally)")
    budget = parser.add_argument_group(
        "error budget (--budget: no loop; --params on each --validate record)")
    budget.add_argument("--budget", action="store_true",
                        help="split the open-loop error of --params on each --validate record "
                        "into edges, knee, SoC-band bias and current classes, and print the RMSE "
                        "left with each part removed")
    budget.add_argument("--knee-s", type=float, default=None,
                        help="knee span before the cut-off [s] (default 60)")
    budget.add_argument("--edge-step-a", type=float, default=None,
                        help="logged current step |ΔI| that marks an edge [A] (default 0.5)")
    budget.add_argument("--current-bins", action="store_true",
                        help="also the mean error per bin of the model current")
    _score_option(parser, (".csv", ".mat"), "cell record")
    control = parser.add_argument_group(
        "control records (the same records without the fault looked for: a candidate counts "
        "only when it helps --validate significantly more than --control-validate)")
    control.add_argument("--control-data", default=None, nargs="+",
                         type=InputFile(".csv", ".mat", what="record"),
                         help="calibration records of the control (with --control-validate)")
    control.add_argument("--control-validate", default=None, nargs="+",
                         type=InputFile(".csv", ".mat", what="record"),
                         help="validation records of the control: the --validate records' "
                         "samples without the fault, one per --validate record")


def _score_option(parser: argparse.ArgumentParser, suffixes: tuple[str, ...], what: str) -> None:
    parser.add_argument("--score", default=None, nargs="+",
                        type=InputFile(*suffixes, what="record"),
                        help=f"untouched score {what}(s): never fitted on nor used to choose; "
                        "baseline and final are reported on them")


def _score_paths(args: argparse.Namespace) -> list[str]:
    """The ``--score`` files; one refused when it is also a ``--data`` or ``--validate`` file."""
    both = {Path(p).resolve() for p in [*(args.data or []), *(args.validate or [])]}
    for p in args.score or []:
        if Path(p).resolve() in both:
            raise InputError(f"--score {p}: also given as --data or --validate, expected a "
                             "record the loop never fits on nor chooses with")
    return list(args.score or [])


def _thermal_args(parser: argparse.ArgumentParser) -> None:
    _common(parser)
    parser.add_argument("--config", required=True, type=InputFile(".toml", what="car config"),
                        help="car config TOML (e.g. config/et17.toml)")
    parser.add_argument("--save-params", default=None,
                        type=OutputFile(".toml", what="motor thermal file"),
                        help="write the final motor thermal file (the car's motor file with the "
                        "fitted [losses], [ambient], [calibration]) here")


def _vehicle_args(parser: argparse.ArgumentParser) -> None:
    _common(parser, many=True)
    parser.add_argument("--mass-kg", type=float, required=True, help="vehicle test mass [kg]")
    parser.add_argument("--save-params", default=None,
                        type=OutputFile(".json", what="vehicle parameter file"),
                        help="write the final vehicle parameter file (controller format) here")
    _score_option(parser, (".csv",), "trip CSV")


def _loop_kwargs(args: argparse.Namespace, min_gain: float | None = None) -> dict[str, Any]:
    """The loop's options from the command line (``min_gain``: the default of this model)."""
    kw: dict[str, Any] = {} if min_gain is None else {"min_gain": min_gain}
    if args.min_gain is not None:
        if not 0.0 <= args.min_gain < 1.0:
            raise InputError(f"--min-gain {args.min_gain}: expected a fraction 0 ≤ g < 1")
        kw["min_gain"] = args.min_gain
    if getattr(args, "choose_by", None) is not None:
        kw["choose_by"] = args.choose_by
    if args.swap:
        kw["swap"] = True
    if args.max_steps is not None:
        if args.max_steps < 0:
            raise InputError(f"--max-steps {args.max_steps}: expected ≥ 0")
        kw["max_steps"] = args.max_steps
    set_quiet(args.quiet)
    kw["progress"] = note  # each candidate as it is tried: on a terminal, not when piped
    return kw


def _finite(obj: Any) -> Any:
    """JSON-safe copy: non-finite floats become null (the JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _finish(args: argparse.Namespace, problem: Any, result: Any, extra: dict[str, Any]) -> int:
    from sim_harness.diagnose.core import format_table, report_dict

    out = report_dict(problem, result)
    out["inputs"] = extra
    if args.plots:
        from sim_harness.diagnose.plots import residual_plots

        out["plots"] = residual_plots(problem, result, Path(args.plots))
    path = Path(args.json)
    write_text_atomic(path, json.dumps(_finite(out), indent=1, ensure_ascii=False,
                                       allow_nan=False) + "\n")
    print(format_table(problem, result))
    print(f"wrote {path}")
    return 0


def _given(args: argparse.Namespace, names: tuple[str, ...]) -> list[str]:
    """The options among ``names`` that were given, as ``--option-name``."""
    return ["--" + n.replace("_", "-") for n in names if getattr(args, n) not in (None, False)]


def _run_budget(args: argparse.Namespace) -> int:
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.registry import default_data_dir, load_registry
    from sim_harness.diagnose.budget import budget_report, residuals

    stray = _given(args, _LOOP_ONLY)
    if stray:
        raise InputError(f"--budget runs no loop: {', '.join(stray)} not expected (give --params "
                         "and --validate)")
    if args.params is None:
        raise InputError("--budget needs --params P.json, the cell parameter file to budget")
    set_quiet(args.quiet)
    params = load_cell_parameters(args.params)
    registry = None
    if default_data_dir() is not None:
        try:
            registry = load_registry()  # registered files: their ambient and sha256 check
        except InputError:
            registry = None
    res = residuals(params, args.validate, registry)
    text, doc = budget_report(Path(args.params).name,
                              res, 60.0 if args.knee_s is None else args.knee_s,
                              0.5 if args.edge_step_a is None else args.edge_step_a,
                              args.current_bins)
    print(text)
    if args.json:
        path = Path(args.json)
        write_text_atomic(path, json.dumps(_finite(doc), indent=1, ensure_ascii=False,
                                           allow_nan=False) + "\n")
        print(f"wrote {path}")
    return 0


def _run_battery(args: argparse.Namespace) -> int:
    if args.budget:
        return _run_budget(args)
    missing = [f"--{n.replace('_', '-')}" for n in _LOOP_REQUIRED if getattr(args, n) is None]
    if missing:
        raise InputError(f"the following arguments are required: {', '.join(missing)} (or "
                         "--budget for the error budget of --params)")
    stray = _given(args, _BUDGET_ONLY)
    if stray:
        raise InputError(f"{', '.join(stray)}: only with --budget")
    return _run_loop_battery(args)


def _run_loop_battery(args: argparse.Namespace) -> int:
    from controller.battery.params import load_cell_parameters, save_cell_parameters
    from sim_harness.datasets.registry import sha256_of
    from sim_harness.diagnose.battery import BatteryProblem
    from sim_harness.diagnose.battery_data import load_cell_data
    from sim_harness.diagnose.core import run_loop
    from sim_harness.identify.drive import load_ocv_csv

    q = args.capacity_ah
    if not q > 0 or q > 2000:
        raise InputError(f"--capacity-ah {q}: expected a cell capacity in Ah (0 < Q ≤ 2000)")
    ocv = load_ocv_csv(args.ocv)
    base = load_cell_parameters(args.params) if args.params else None
    v_min = base.voltage_min_v if base is not None else float(min(2.5, ocv.ocv_v.min()))
    period = args.fit_period_s
    if not 0.0 < period <= 60.0:
        raise InputError(f"--fit-period-s {period}: expected a period in seconds (0 < P ≤ 60)")
    cal = [load_cell_data(p, q, v_min, period) for p in args.data]
    val = [load_cell_data(p, q, v_min, period) for p in args.validate]
    scores = [load_cell_data(p, q, v_min, period) for p in _score_paths(args)]
    if args.initial_soc is not None and not 0.0 <= args.initial_soc <= 1.0:
        raise InputError(f"--initial-soc {args.initial_soc}: expected a fraction 0..1")
    problem = BatteryProblem(cal, val, ocv.soc, ocv.ocv_v, q, base,
                             initial_soc=args.initial_soc, scores=scores)
    loop_kw = _loop_kwargs(args, MIN_GAIN_BATTERY)
    if (args.control_data is None) != (args.control_validate is None):
        raise InputError("--control-data and --control-validate go together (the control's "
                         "calibration and validation records)")
    if args.control_data is not None:
        ctrl_val = [load_cell_data(p, q, v_min, period) for p in args.control_validate]
        if [int(r.mask.sum()) for r in ctrl_val] != [int(r.mask.sum()) for r in val]:
            raise InputError(
                "--control-validate: samples per record "
                f"{[int(r.mask.sum()) for r in ctrl_val]}, --validate "
                f"{[int(r.mask.sum()) for r in val]}: expected the same records (one per "
                "--validate record, the same samples) without the fault")
        if loop_kw.get("choose_by", "pooled") != "pooled":
            raise InputError("--control-data: only with --choose-by pooled")
        loop_kw["control"] = BatteryProblem(
            [load_cell_data(p, q, v_min, period) for p in args.control_data], ctrl_val,
            ocv.soc, ocv.ocv_v, q, base, initial_soc=args.initial_soc)

    def one_or_list(items: list[str]) -> str | list[str]:
        return items[0] if len(items) == 1 else items

    result = run_loop(problem, **loop_kw)
    if args.save_params:
        params = result.final.params
        from dataclasses import replace

        prov = {"source": "powerctl diagnose battery",
                "method": "residual loop (docs/diagnose.md): baseline + "
                          + (", ".join(result.final.effects) or "no effect"),
                "calibration_file": one_or_list([str(p) for p in args.data]),
                "calibration_sha256": one_or_list([sha256_of(Path(p)) for p in args.data]),
                "validation_file": one_or_list([str(p) for p in args.validate]),
                "validation_sha256": one_or_list([sha256_of(Path(p)) for p in args.validate]),
                "ocv_file": str(args.ocv), "ocv_sha256": ocv.sha256,
                "base_params": args.params,
                "fitted_values": {k: round(v, 9) for k, v in result.final.values.items()},
                "validation_rmse_mv": round(result.final_char.stats.rmse, 3)}
        save_cell_parameters(replace(params, provenance=prov), args.save_params)
    return _finish(args, problem, result, {"data": one_or_list(args.data),
                                           "validate": one_or_list(args.validate),
                                           "ocv": args.ocv, "capacity_ah": q,
                                           "params": args.params,
                                           "initial_soc": args.initial_soc,
                                           "score": args.score,
                                           **({"control_data": args.control_data,
                                               "control_validate": args.control_validate}
                                              if args.control_data else {})})


def _run_thermal(args: argparse.Namespace) -> int:
    from sim_harness.diagnose.core import run_loop
    from sim_harness.diagnose.thermal import (
        ThermalProblem,
        load_thermal_csv,
        motor_setup,
        write_motor_file,
    )

    setup = motor_setup(args.config)
    cal = load_thermal_csv(args.data)
    val = load_thermal_csv(args.validate)
    problem = ThermalProblem(cal, val, setup)
    result = run_loop(problem, **_loop_kwargs(args))
    if args.save_params:
        try:
            write_motor_file(problem, result.final, args.save_params)
        except OSError as exc:
            raise InputError(f"--save-params {args.save_params}: cannot write the motor file "
                             f"({exc.strerror})") from None
    return _finish(args, problem, result, {"data": args.data, "validate": args.validate,
                                           "config": args.config})


def _run_vehicle(args: argparse.Namespace) -> int:
    from controller.vehicle.params import save_vehicle_parameters
    from sim_harness.diagnose.core import run_loop
    from sim_harness.diagnose.vehicle import VehicleProblem, load_vehicle_records

    if not 0 < args.mass_kg < 100000:
        raise InputError(f"--mass-kg {args.mass_kg}: expected a vehicle mass in kg")
    cal = load_vehicle_records(args.data)
    val = load_vehicle_records(args.validate)
    scores = load_vehicle_records(_score_paths(args))
    problem = VehicleProblem(cal, val, args.mass_kg, scores=scores)
    result = run_loop(problem, **_loop_kwargs(args))
    if args.save_params:
        save_vehicle_parameters(problem.final_parameters(result.final), args.save_params)
    return _finish(args, problem, result, {"data": args.data, "validate": args.validate,
                                           "mass_kg": args.mass_kg, "score": args.score})


#: What ``diagnose blind`` does (its ``--help``).
BLIND_DESCRIPTION = (
    "Measured records with one effect of known size injected (Panasonic 18650PF drive cycles:"
    " a current offset, a current gain, an OCV offset, a capacity fade; BMW i3 trips: a constant"
    " auxiliary load), each run through the residual loop beside the same records without it"
    " (the control): from the plain baseline and from the control's fitted model. Prints the"
    " table of injected and fitted sizes and what the loop named; writes DIR/blind.json (every"
    " row), DIR/blind.md (the tables), DIR/summary_blind.json (the counts) and, without --fast,"
    " DIR/blind_full_report.txt (one full loop report). About 40 minutes on two cores; --fast:"
    " one record set, two injections, one trip pair (one to two minutes). Never reads the holdout"
    " records."
)


def _blind_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=OutputDir(what="output folder"),
                        help="folder for the records' CSVs, blind.json, blind.md,"
                        " summary_blind.json and blind_full_report.txt (created)")
    parser.add_argument("--data-dir", default=None, type=InputDir(what="data folder"),
                        help="the data folder holding panasonic-18650pf/ and bmw-i3-real-driving/"
                        " (default: POWERCTL_DATA or ../shared/data)")
    parser.add_argument("--fast", action="store_true",
                        help="the fast subset: one record set, two injections, one trip pair")
    parser.add_argument("--plots", default=None, type=OutputDir(what="plot folder"),
                        help="folder for the before/after residual plots of every battery case "
                        "(one subfolder per case and loop start; created)")
    add_quiet_option(parser, also="no case-by-case lines, only the final tables")


def _run_blind(args: argparse.Namespace) -> int:
    from sim_harness.datasets.registry import resolve_data_dir
    from sim_harness.diagnose.realdata import run_blind

    set_quiet(args.quiet)
    data_dir = resolve_data_dir(args.data_dir)
    for sub in ("panasonic-18650pf", "bmw-i3-real-driving"):
        if not (data_dir / sub).is_dir():
            raise InputError(f"--data-dir {data_dir}: no {sub}/ folder, expected the data folder"
                             " of the Panasonic 18650PF and BMW i3 data sets")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = run_blind(data_dir, out, fast=args.fast, say=print, quiet=args.quiet,
                        plots=None if args.plots is None else Path(args.plots))
    write_text_atomic(out / "summary_blind.json", json.dumps(summary, indent=1) + "\n")
    print(f"wrote {out / 'blind.json'}, {out / 'blind.md'} and {out / 'summary_blind.json'}")
    return 0


DIAGNOSE_BATTERY = Command(
    help="residual loop on a battery ECM: find, add and score missing effects",
    add_arguments=_battery_args,
    run=_run_battery,
    description=DESCRIPTION,
)
DIAGNOSE_THERMAL = Command(
    help="residual loop on the motor LPTN: find, add and score missing heat paths/losses",
    add_arguments=_thermal_args,
    run=_run_thermal,
    description=DESCRIPTION,
)
DIAGNOSE_VEHICLE = Command(
    help="residual loop on the longitudinal vehicle model: find, add and score missing effects",
    add_arguments=_vehicle_args,
    run=_run_vehicle,
    description=DESCRIPTION,
)
DIAGNOSE_BLIND = Command(
    help="the residual loop on measured records with an injected effect of known size (table)",
    add_arguments=_blind_args,
    run=_run_blind,
    description=BLIND_DESCRIPTION,
)
