"""``powerctl fit vehicle`` and ``powerctl validate vehicle`` (entry points in pyproject.toml)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controller.cli_contract import (
    InputFile,
    OutputFile,
    positive_int,
    write_text_atomic,
)
from controller.commands import Command
from controller.errors import InputError
from sim_harness.progress import add_quiet_option, set_quiet

#: A trip record argument (BMW i3 as published, or the generic trip CSV).
TRIP_CSV = InputFile(".csv", what="trip CSV")


def _add_fit_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", nargs="+", required=True, metavar="FILE", type=TRIP_CSV,
                   help="trip CSVs (BMW i3 as published, or generic: time_s, speed_mps, "
                        "voltage_v, current_a, elevation_m[, aux_power_w, ambient_temp_c, "
                        "accel_mps2])")
    p.add_argument("--mass-kg", type=float, required=True, help="vehicle + driver mass [kg]")
    p.add_argument("--out", required=True, type=OutputFile(".json", what="parameter file"),
                   help="output parameter JSON")
    p.add_argument("--model", default="full", choices=["baseline", "full"],
                   help="baseline: the model of Falai et al. 2022 (flat road, no auxiliaries, "
                        "one efficiency); full: grade, auxiliaries, regeneration efficiency, "
                        "temperature road load (default)")
    p.add_argument("--name", default="vehicle", help="name stored in the parameter file")
    p.add_argument("--validate", nargs="+", default=[], metavar="FILE", type=TRIP_CSV,
                   help="held-out trips: scored after the fit, recorded in the provenance")
    p.add_argument("--quality", action="store_true", help="print the data-quality report")
    add_quiet_option(p)


def _run_fit(args: argparse.Namespace) -> int:
    from controller.vehicle.params import save_vehicle_parameters
    from sim_harness.vehicle.pipeline import add_validation, fit_vehicle, format_table

    set_quiet(args.quiet)
    params, reports = fit_vehicle(list(args.data), args.mass_kg, args.model, args.name)
    if args.validate:
        params = add_validation(params, list(args.validate))
    if args.quality:
        for q in reports:
            print(q.text())
    out = Path(args.out)
    save_vehicle_parameters(params, out)
    p = params
    print(f"{p.name}: m = {p.mass_kg:.0f} kg, m_r = {p.rotating_mass_kg:.1f} kg, "
          f"A = {p.road_load_a_n:.1f} N, B = {p.road_load_b_n_per_mps:.3f} N s/m, "
          f"C = {p.road_load_c_n_per_mps2:.4f} N s²/m², η_b2r = {p.drive_efficiency:.3f}, "
          f"η_regen = {p.regen_efficiency}, P_base = {p.aux_base_power_w:.0f} W, "
          f"k_f = {p.rolling_temp_coeff_per_k:.4f} 1/K")
    from sim_harness.vehicle.metrics import TripMetrics

    rows = [TripMetrics(**r) for r in p.provenance["fit_metrics"]]
    print("fit trips:")
    print(format_table(rows))
    if args.validate:
        print("validation trips:")
        print(format_table([TripMetrics(**r) for r in p.provenance["validation_metrics"]]))
    print(f"wrote {out}")
    return 0


def _add_validate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", required=True,
                   type=InputFile(".json", what="vehicle parameter file"),
                   help="vehicle parameter JSON (powerctl fit vehicle)")
    p.add_argument("--data", nargs="+", required=True, metavar="FILE", type=TRIP_CSV,
                   help="trip CSVs")
    p.add_argument("--json", dest="json_out", type=OutputFile(".json"),
                   help="write the per-trip metrics as JSON here")
    p.add_argument("--battery", metavar="FILE", type=InputFile(".json", what="cell parameter file"),
                   help="global model (Falai et al. 2022, §3.3): cell ECM parameter JSON; the "
                        "measured current drives it and its power drives the vehicle model")
    p.add_argument("--series", type=positive_int, default=None,
                   help="cells in series for --battery (default 96, the BMW i3)")
    p.add_argument("--quality", action="store_true", help="print the data-quality report")
    add_quiet_option(p)


def _run_validate(args: argparse.Namespace) -> int:
    from controller.vehicle.params import load_vehicle_parameters
    from sim_harness.progress import track
    from sim_harness.vehicle.evaluate import evaluate_trip
    from sim_harness.vehicle.pipeline import format_table, load_checked

    set_quiet(args.quiet)
    params = load_vehicle_parameters(args.params)
    cell = None
    if args.battery:
        from controller.battery.params import load_cell_parameters

        cell = load_cell_parameters(args.battery)
    elif args.series is not None:
        raise InputError("--series is the cell count of the --battery model: give it with"
                         " --battery")
    loaded = load_checked(list(args.data))
    rows = []
    for trip, sig, report in track(loaded, desc="validate vehicle", unit=" trip"):
        if args.quality:
            print(report.text())
        if trip.ambient_temp_c is None and params.rolling_temp_coeff_per_k != 0.0:
            print(f"note: {Path(trip.file).name} has no ambient_temp_c: road load taken at the "
                  f"reference {params.reference_temp_c:g} °C")
        if (trip.accel_mps2 is None and params.use_grade and trip.elevation_suspect is not None
                and trip.elevation_suspect.mean() > 0.5):
            print(f"note: {Path(trip.file).name} has no accel_mps2 and its elevation is frozen "
                  f"or a straight line on {100 * trip.elevation_suspect.mean():.0f} % of the "
                  "samples: grade taken from the elevation there")
        power = None
        if cell is not None:
            from sim_harness.vehicle.pack_ecm import modelled_battery_power_w

            power = modelled_battery_power_w(cell, trip, args.series or 96)
        row, _ = evaluate_trip(params, trip, sig, battery_power_w=power,
                               label=Path(trip.file).name)
        rows.append(row)
    print(format_table(rows))
    if args.json_out:
        write_text_atomic(args.json_out,
                          json.dumps({"trips": [r.to_dict() for r in rows]}, indent=2) + "\n")
    return 0


FIT_VEHICLE = Command(
    help="identify the longitudinal vehicle model (Falai et al. 2022, §2.4.2) on driving records",
    add_arguments=_add_fit_arguments,
    run=_run_fit,
    description="The procedure of Falai et al. 2022, §2.4.2: coastdown phases → A, C (eq. 20); "
                "m_r, η_b2r (eq. 21), iterated; the full model "
                "adds grade, auxiliaries, regeneration efficiency and temperature road load.",
)

VALIDATE_VEHICLE = Command(
    help="score a vehicle parameter file on trips: speed RMSE, R², distance and energy errors",
    add_arguments=_add_validate_arguments,
    run=_run_validate,
    description="Speed simulated from battery power, compared to the record (Falai et al. 2022, "
                "Tables 12–14); JSON {\"trips\": [{file, speed_rmse_mps, r2, distance_measured_km, "
                "distance_model_km, distance_error_pct, energy_error_pct}]}.",
)
