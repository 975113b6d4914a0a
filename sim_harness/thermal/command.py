"""``powerctl thermal describe``, ``powerctl thermal check`` and ``powerctl fit thermal``.

Heavy imports (scipy, matplotlib) happen inside ``run`` only.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from controller.cli_contract import (
    InputFile,
    OutputFile,
    atomic_path,
    positive_float,
    write_text_atomic,
)
from controller.commands import Command
from controller.errors import InputError
from sim_harness.progress import add_quiet_option, note, set_quiet

REPO = Path(__file__).resolve().parents[2]


def _config_arg(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument(
        "--config",
        required=required,
        default=None if required else str(REPO / "config" / "et17.toml"),
        type=InputFile(".toml", what="vehicle config or motor file"),
        help="vehicle config whose [motor] table names thermal_params, or a motor TOML file",
    )


def _write_json(path: str, doc: object) -> None:
    write_text_atomic(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")


# --- describe ---------------------------------------------------------------------------------


def format_derivation(config: str) -> str:
    """The derivation table (every C and R with formula and numbers) as text."""
    from controller.thermal.params import load_motor_thermal_parameters
    from controller.thermal.predictor import predictor_for
    from controller.thermal.tooth import derive_tooth_network, tooth_copies

    params = load_motor_thermal_parameters(config)
    d = derive_tooth_network(params)
    net = d.network
    lines = [
        f"motor: {params.motor}",
        f"parameters: {params.source_path} (sha256 {params.source_sha256[:16]}…)",
        f"network: {params.symmetry} of 1/{params.n_teeth} of the motor ({tooth_copies(params):g} "
        f"copies make the motor), {net.n_nodes} nodes, boundary: coolant; sensor node: "
        f"{net.sensor_node}",
        f"heat path order: {' → '.join(net.heat_path)} → coolant",
        f"calibration: convection × {params.calibration.convection_scale:g}, contact "
        f"+{params.calibration.contact_scale:g} × {params.contact_typical_m2k_w:g} m²K/W, "
        f"capacitance ×{params.calibration.capacitance_scale:g}",
        f"layer conduction: {params.layer_conduction} (winding/insulation); stator–hub contact "
        f"resistance {params.contact_total_m2k_w:g} m²K/W",
        "",
        f"{'kind':<5}{'quantity':<40}{'value':>12}  {'unit':<8}formula | numbers",
    ]
    for row in d.rows:
        lines.append(
            f"{row.kind:<5}{row.name:<40}{row.value:>12.5g}  {row.unit:<8}"
            f"{row.formula} | {row.numbers}"
        )
    total_c = sum(net.capacitance_j_k) * tooth_copies(params)
    r_net = net.loss_resistance_k_w()
    runaway = predictor_for(net).runaway_current_a()
    lines.append("")
    lines.append(
        f"winding → coolant (hottest rise per W of copper loss, α = 0): {r_net:.4g} K/W per "
        f"network, {r_net / tooth_copies(params):.4g} K/W for the whole motor; no steady state "
        f"above {runaway:.1f} A RMS (copper-loss feedback)"
    )
    lines.append(f"total heat capacity of the motor's modelled parts: {total_c:.4g} J/K")
    lines.append(
        f"copper loss per network: Q = {net.resistance_ref_ohm * 1e3:.5g} mΩ "
        f"[1 + {net.alpha_per_k:g} (T - {net.resistance_ref_temp_c:g} °C)] I_rms², shared "
        "equally by the winding sections; motor total = copies × Q = 3 R_phase(T) I_rms²"
    )
    conv = params.current
    lines.append(
        f"DTI AC current (peak, 'Apk') to RMS: I_rms = |I_pk| × {conv.peak_to_rms:.6g} × "
        f"{conv.pwm_ripple_factor:g} (PWM ripple factor)"
    )
    return "\n".join(lines)


def _describe_args(parser: argparse.ArgumentParser) -> None:
    _config_arg(parser)


def _describe_run(args: argparse.Namespace) -> int:
    print(format_derivation(args.config))
    return 0


DESCRIBE = Command(
    help="table of every derived thermal R and C of the motor tooth network, with formulas",
    add_arguments=_describe_args,
    run=_describe_run,
)


# --- check ------------------------------------------------------------------------------------


def _check_args(parser: argparse.ArgumentParser) -> None:
    _config_arg(parser)
    parser.add_argument(
        "--current",
        type=float,
        default=None,
        help="constant RMS current [A] (default: the vehicle's [motor] max_current_a)",
    )
    parser.add_argument("--coolant", type=float, default=25.0,
                        help="coolant temperature [°C] (default 25)")
    parser.add_argument("--duration", type=positive_float, default=1800.0,
                        help="simulated time [s] (default 1800)")
    parser.add_argument("--dt", type=positive_float, default=0.1,
                        help="model step [s] (default 0.1)")
    parser.add_argument(
        "--plot", default=None, type=OutputFile(".png"),
        help="write node temperatures over time to this PNG"
    )
    parser.add_argument("--json", default=None, type=OutputFile(".json"),
                        help="write the check figures to this JSON file")


def _check_run(args: argparse.Namespace) -> int:
    from controller.thermal.model import MotorThermalModel
    from controller.thermal.params import load_motor_thermal_parameters, resolve_motor_file
    from sim_harness.thermal.check import format_check, plot_check, run_check

    params = load_motor_thermal_parameters(args.config)
    current = args.current
    if current is None:
        _, vehicle_motor = resolve_motor_file(args.config)
        current = vehicle_motor.get("max_current_a")
        if not isinstance(current, int | float):
            raise InputError("--current not given and the config has no [motor] max_current_a")
    if not (args.dt > 0.0 and math.isfinite(args.dt)):
        raise InputError(f"--dt {args.dt}: expected a positive step in seconds")
    model = MotorThermalModel(params, args.dt, args.coolant)
    result = run_check(model, float(current), args.coolant, args.duration, params.t_max_c)
    print(
        f"constant {float(current):g} A RMS, coolant {args.coolant:g} °C, {args.duration:g} s, "
        f"step {args.dt:g} s ({params.source_path})"
    )
    print(format_check(result))
    if args.plot:
        with atomic_path(args.plot) as tmp:
            plot_check(result, str(tmp))
        print(f"plot: {args.plot}")
    if args.json:
        _write_json(args.json, result.to_json())
        print(f"json: {args.json}")
    return 0


CHECK = Command(
    help="consistency check: constant current, fixed coolant (Quilici et al. 2026, Fig. 6b)",
    add_arguments=_check_args,
    run=_check_run,
)


# --- fit thermal ------------------------------------------------------------------------------


def _fit_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data",
        required=True,
        type=InputFile(".csv", what="motor temperature record"),
        help="CSV with columns time_s, i_rms_a, speed_rpm, coolant_c, winding_c",
    )
    parser.add_argument(
        "--config",
        default=str(REPO / "config" / "motors" / "emrax188hv.toml"),
        type=InputFile(".toml", what="motor file or vehicle config"),
        help="motor thermal TOML or vehicle config (default: the repository's "
        "config/motors/emrax188hv.toml)",
    )
    parser.add_argument(
        "--out", default=None, type=OutputFile(".toml", what="motor file"),
        help="write the calibrated motor parameter file (TOML) here"
    )
    parser.add_argument("--json", default=None, type=OutputFile(".json"),
                        help="write errors and scale factors to this JSON")
    parser.add_argument(
        "--validate",
        default=None,
        type=InputFile(".csv", what="motor temperature record"),
        help="second CSV (same columns) the fit never sees: report a priori and calibrated errors",
    )
    parser.add_argument(
        "--target-node",
        default=None,
        help="model node compared with winding_c (default: the sensor node)",
    )
    parser.add_argument(
        "--prior-k",
        type=float,
        default=0.1,
        help="weak prior: K of RMS error per e-fold away from the start (0 = off; default 0.1)",
    )
    add_quiet_option(parser)


def _fit_run(args: argparse.Namespace) -> int:
    from controller.thermal.params import load_motor_thermal_parameters
    from sim_harness.thermal.fit import (
        SCALE_NAMES,
        error_stats,
        fit_thermal,
        read_thermal_csv,
        simulate_log,
        write_calibrated,
    )

    params = load_motor_thermal_parameters(args.config)
    log = read_thermal_csv(args.data)
    if not (args.prior_k >= 0.0 and math.isfinite(args.prior_k)):
        raise InputError(f"--prior-k {args.prior_k}: expected a number >= 0")
    set_quiet(args.quiet)
    note(f"fit thermal: least squares on {log.n} samples ...")
    fit = fit_thermal(params, log, args.target_node, prior_k=args.prior_k)
    print(
        f"data: {log.path} ({log.n} samples, sha256 {log.sha256[:16]}…), model node "
        f"{fit.target_node} vs winding_c; speed_rpm not used (copper-loss-only model)"
    )
    print(f"{'':<10}{'max |e| [K]':>12}{'mean |e| [K]':>14}{'RMSE [K]':>10}{'bias [K]':>10}")
    for label, st in (("before", fit.before), ("after", fit.after)):
        print(
            f"{label:<10}{st['max_abs_error_c']:>12.3f}{st['mean_abs_error_c']:>14.3f}"
            f"{st['rmse_c']:>10.3f}{st['mean_error_c']:>10.3f}"
        )
    print(
        "scale factors: "
        + ", ".join(f"{n} = {getattr(fit.calibration, n):.4g}" for n in SCALE_NAMES)
    )
    doc = fit.to_json(log)
    if args.validate:
        check_log = read_thermal_csv(args.validate)
        measured = check_log.columns["winding_c"]
        calibrated = params.with_calibration(fit.calibration)
        val_stats = {
            "before": error_stats(simulate_log(params, check_log, fit.target_node), measured),
            "after": error_stats(simulate_log(calibrated, check_log, fit.target_node), measured),
        }
        doc["validation"] = {"data": check_log.path, "data_sha256": check_log.sha256, **val_stats}
        print(f"validation on {check_log.path} ({check_log.n} samples, not used by the fit):")
        for label, vst in val_stats.items():
            print(
                f"{label:<10}{vst['max_abs_error_c']:>12.3f}{vst['mean_abs_error_c']:>14.3f}"
                f"{vst['rmse_c']:>10.3f}{vst['mean_error_c']:>10.3f}"
            )
    if args.out:
        write_calibrated(params, fit, log, args.out)
        print(f"calibrated parameters: {args.out}")
    if args.json:
        _write_json(args.json, doc)
        print(f"json: {args.json}")
    return 0


FIT_THERMAL = Command(
    help="fit convection, contact and capacitance scale factors to a measured motor temperature",
    add_arguments=_fit_args,
    run=_fit_run,
)
