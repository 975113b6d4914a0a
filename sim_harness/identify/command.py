"""``powerctl fit battery``: identify cell parameters and write a versioned parameter file.

Two routes:
* default (Panasonic 18650PF HPPC + C/20 from the data registry)::

      powerctl fit battery --out config/cells/panasonic_18650pf_2rc.json [--n-rc 2]

* a dynamic drive record, for cells without a pulse test::

      powerctl fit battery --drive FILE.csv --ocv OCV.csv --capacity-ah Q --out P.json
"""

from __future__ import annotations

import argparse
import shlex
import time

from controller.cli_contract import (
    InputDir,
    InputFile,
    OutputFile,
    options_given,
    positive_float,
    positive_int,
)
from controller.commands import Command
from controller.errors import InputError
from sim_harness.progress import add_quiet_option

#: Options of each route and their defaults (None in the parser: "not given" is visible).
HPPC_DEFAULTS: dict[str, object] = {
    "data_dir": None, "max_pulse_c_rate": 6.0, "ocv_mode": "rests", "free_tau": False,
    "temperatures": None, "no_current_delay": False,
}
DRIVE_DEFAULTS: dict[str, object] = {
    "ocv": None, "capacity_ah": None, "soc0": None, "knots": 5, "chemistry": "unknown",
    "voltage_min_v": 2.5, "voltage_max_v": 4.2,
}


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=OutputFile(".json", what="parameter file"),
                        help="parameter file to write (JSON)")
    parser.add_argument("--n-rc", type=int, choices=(1, 2), default=2, help="RC branches (2)")
    parser.add_argument("--name", default=None, help="cell name stored in the file")
    add_quiet_option(parser)
    hppc = parser.add_argument_group("HPPC route (default: Panasonic 18650PF data)")
    hppc.add_argument("--data-dir", type=InputDir(what="data folder"),
                      help="data folder (default $POWERCTL_DATA or ../shared/data)")
    hppc.add_argument(
        "--max-pulse-c-rate",
        type=positive_float,
        help="use HPPC pulses up to this C-rate (default 6: every complete 0.5-6 C pulse)",
    )
    hppc.add_argument(
        "--ocv-mode",
        choices=("rests", "c20"),
        help="rests: OCV per temperature follows the relaxed HPPC voltages (default); "
        "c20: the 25 °C C/20 curve at every temperature",
    )
    hppc.add_argument(
        "--free-tau",
        action="store_true",
        help="keep each SoC level's own time constants (default: one τ_k per temperature)",
    )
    hppc.add_argument(
        "--temperatures",
        type=float,
        nargs="+",
        metavar="T",
        help="ambient temperatures (°C) of the HPPC tests to use (default: all)",
    )
    hppc.add_argument(
        "--no-current-delay",
        action="store_true",
        help="do not fit the tester's current-to-voltage sampling skew on the pulse edges "
        "(default: fitted and stored as provenance.measurement_chain for validation)",
    )
    drive = parser.add_argument_group("drive-record route")
    drive.add_argument("--drive", type=InputFile(".csv", what="drive record"),
                       help="drive record CSV (time_s, current_a, ...)")
    drive.add_argument("--ocv", type=InputFile(".csv", what="OCV table"),
                       help="OCV CSV with columns soc (0..1), ocv_v")
    drive.add_argument("--capacity-ah", type=positive_float, help="cell capacity [Ah]")
    drive.add_argument(
        "--soc0",
        type=float,
        help="initial SoC 0..1 (default: the record's soc column, else OCV at the first voltage)",
    )
    drive.add_argument("--knots", type=positive_int, help="SoC knots of R0/R_k tables (5)")
    drive.add_argument("--chemistry", help="chemistry stored in the file (default: unknown)")
    drive.add_argument("--voltage-min-v", type=positive_float, help="cell V min (2.5)")
    drive.add_argument("--voltage-max-v", type=positive_float, help="cell V max (4.2)")


def _apply_route(args: argparse.Namespace) -> None:
    """Refuse the other route's options; fill in this route's defaults."""
    mine, other, route = ((DRIVE_DEFAULTS, HPPC_DEFAULTS, "the drive-record route (--drive)")
                          if args.drive is not None else
                          (HPPC_DEFAULTS, DRIVE_DEFAULTS, "the HPPC route (no --drive)"))
    wrong = options_given(args, *other)
    if wrong:
        hint = "add --drive FILE.csv" if args.drive is None else "leave them out with --drive"
        raise InputError(f"{', '.join(wrong)}: not an option of {route} ({hint})")
    for key, default in mine.items():
        if getattr(args, key) is None:
            setattr(args, key, default)


def _command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this fit (rebuilt from the parsed options)."""
    words = ["powerctl", "fit", "battery", "--out", str(args.out), "--n-rc", str(args.n_rc)]
    if args.drive is not None:
        words += [
            "--drive",
            args.drive,
            "--ocv",
            args.ocv,
            "--capacity-ah",
            f"{args.capacity_ah:g}",
        ]
        words += ["--knots", str(args.knots)]
        if args.soc0 is not None:
            words += ["--soc0", f"{args.soc0:g}"]
    else:
        words += ["--max-pulse-c-rate", f"{args.max_pulse_c_rate:g}", "--ocv-mode", args.ocv_mode]
        if args.free_tau:
            words.append("--free-tau")
        if args.no_current_delay:
            words.append("--no-current-delay")
        if args.temperatures is not None:
            words += ["--temperatures", *(f"{t:g}" for t in args.temperatures)]
    if args.name:
        words += ["--name", args.name]
    return " ".join(shlex.quote(w) for w in words)


def _run_drive(args: argparse.Namespace) -> int:
    from controller.battery.params import save_cell_parameters
    from sim_harness.datasets.loaders import load_record
    from sim_harness.identify.drive import (
        DriveFitOptions,
        fit_drive,
        initial_soc_from_rest,
        load_ocv_csv,
    )

    if args.ocv is None or args.capacity_ah is None:
        raise InputError("--drive needs --ocv OCV.csv and --capacity-ah Q")
    if args.capacity_ah > 2000.0:
        raise InputError(f"--capacity-ah {args.capacity_ah:g}: expected the cell capacity in Ah"
                         " (mAh given?)")
    if args.soc0 is not None and not 0.0 <= args.soc0 <= 1.0:
        raise InputError(f"--soc0 must be a fraction 0..1, got {args.soc0}")
    record = load_record(args.drive, capacity_ah=args.capacity_ah)
    ocv = load_ocv_csv(args.ocv)
    if args.soc0 is not None:
        soc0 = float(args.soc0)
    elif record.soc is not None:
        soc0 = float(record.soc[0])
    else:
        soc0 = initial_soc_from_rest(ocv, float(record.voltage_v[0]))
    options = DriveFitOptions(
        n_rc=args.n_rc,
        n_knots=args.knots,
        voltage_min_v=args.voltage_min_v,
        voltage_max_v=args.voltage_max_v,
    )
    t0 = time.perf_counter()
    params = fit_drive(
        record,
        ocv,
        args.capacity_ah,
        soc0,
        options,
        name=args.name or record.name,
        chemistry=args.chemistry,
        command=_command_line(args),
    )
    save_cell_parameters(params, args.out)
    res = params.provenance["fit_residuals"]
    print(
        f"wrote {args.out}: {params.n_rc}RC from {record.source.name}, voltage RMSE "
        f"{res['voltage_rmse_mv']:.1f} mV over {res['samples']} samples "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    return 0


def _run_hppc(args: argparse.Namespace) -> int:
    from controller.battery.params import save_cell_parameters
    from sim_harness.datasets.registry import load_registry
    from sim_harness.identify.build import HppcFitOptions, fit_panasonic

    registry = load_registry(args.data_dir)
    options = HppcFitOptions(
        n_rc=args.n_rc,
        max_pulse_c_rate=args.max_pulse_c_rate,
        ocv_mode=args.ocv_mode,
        tau_per_temperature=not args.free_tau,
        temperatures_c=None if args.temperatures is None else tuple(args.temperatures),
        fit_current_delay=not args.no_current_delay,
    )
    t0 = time.perf_counter()
    params, fits, _ = fit_panasonic(registry, options, command=_command_line(args))
    if args.name:
        from dataclasses import replace

        params = replace(params, name=args.name)
    save_cell_parameters(params, args.out)
    print(f"wrote {args.out}: {params.n_rc}RC, {len(fits)} temperatures")
    print(" T_cell[°C]  Q[Ah]  rest-fit[mV]  sets ok/all  pulse-fit RMSE median/max [mV]")
    for f in sorted(fits, key=lambda f: f.temperature_c, reverse=True):
        ok = [p for p in f.pulses if p.ok]
        rm = sorted(p.rmse_v * 1e3 for p in ok)
        print(
            f" {f.temperature_c:9.1f}  {f.rests.capacity_ah:.3f}  {f.rests.rmse_v * 1e3:11.1f}"
            f"  {len(ok):5d}/{len(f.pulses):<5d}  {rm[len(rm) // 2]:.2f} / {rm[-1]:.2f}"
        )
    chain = params.provenance.get("measurement_chain")
    if chain is not None:
        res = chain["edge_residual_rmse_mohm"]
        print(
            f"current-to-voltage skew (HPPC pulse edges): current delayed by "
            f"{chain['current_delay_s'] * 1e3:.1f} ms; edge residual {res['without_delay']:.1f} "
            f"-> {res['with_delay']:.1f} mOhm over {chain['n_edge_samples']} edge samples"
        )
    print(f"fit time {time.perf_counter() - t0:.1f} s")
    return 0


def _run(args: argparse.Namespace) -> int:
    from sim_harness.progress import set_quiet

    set_quiet(args.quiet)
    _apply_route(args)
    if args.drive is not None:
        return _run_drive(args)
    return _run_hppc(args)


FIT_BATTERY = Command(
    help="fit cell ECM parameters (Panasonic HPPC + C/20, or a drive record)",
    add_arguments=_add_arguments,
    run=_run,
    description=(
        "Identify n-RC ECM parameters and write a versioned JSON parameter file with provenance. "
        "Default route: the Panasonic 18650PF C/20 OCV and HPPC tests from the data registry "
        "(no drive cycle is used). With --drive FILE.csv --ocv OCV.csv --capacity-ah Q: fit R0, "
        "R_k and tau_k to a dynamic drive record."
    ),
)
