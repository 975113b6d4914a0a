"""The vehicle fit's tables (docs/vehicle.md) from the parameter files in config/vehicles and
the data: ``python -m sim_harness.vehicle.report [--data-dir DIR]``.

Prints (markdown): the data-quality report of all trips, then per-trip tables in Falai et al.'s
(2022) format for the baseline (Falai et al.'s (2022) model and procedure), the best model and the
global model (measured current → pack ECM → power → best vehicle model), on the fit and on the
validation trips.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from sim_harness.vehicle.metrics import TripMetrics

#: The split chosen before any fit: alternate trips in each season (both seasons in both sets).
FIT_TRIPS = ["TripA01", "TripA03", "TripA05", "TripA07", "TripA09",
             "TripB02", "TripB05", "TripB11", "TripB16"]
VALIDATION_TRIPS = ["TripA02", "TripA04", "TripA06", "TripA08", "TripA10",
                    "TripB03", "TripB06", "TripB13", "TripB17"]
BMW_FOLDER = "bmw-i3-real-driving"
CONFIG = Path(__file__).resolve().parents[2] / "config" / "vehicles"


def data_root() -> Path | None:
    """$POWERCTL_DATA, else <repo>/../shared/data; None when absent."""
    env = os.environ.get("POWERCTL_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"
    return root if (root / BMW_FOLDER).is_dir() else None


def markdown_table(rows: list[TripMetrics]) -> str:
    """Falai et al. (2022), Tables 12–14 layout, plus energy error and a mean-of-absolute-values
    row."""
    out = ["| Trip | RMSE (m/s) | R² | Distance measured (km) | Distance model (km) | "
           "Distance error (%) | Energy error (%) |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r.file} | {r.speed_rmse_mps:.3f} | {r.r2:.3f} | "
                   f"{r.distance_measured_km:.2f} | {r.distance_model_km:.2f} | "
                   f"{r.distance_error_pct:+.2f} | {r.energy_error_pct:+.2f} |")
    n = len(rows)
    out.append(f"| mean of \\|·\\| | {sum(r.speed_rmse_mps for r in rows) / n:.3f} | "
               f"{sum(r.r2 for r in rows) / n:.3f} | | | "
               f"{sum(abs(r.distance_error_pct) for r in rows) / n:.2f} | "
               f"{sum(abs(r.energy_error_pct) for r in rows) / n:.2f} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """Print the report; 2 when the data are absent."""
    from controller.battery.params import load_cell_parameters
    from controller.vehicle.params import load_vehicle_parameters
    from sim_harness.vehicle.evaluate import evaluate_trip
    from sim_harness.vehicle.pack_ecm import modelled_battery_power_w, pack_voltage_rmse_v
    from sim_harness.vehicle.pipeline import load_checked

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data-dir", help="folder holding bmw-i3-real-driving/")
    ap.add_argument("--config-dir", default=str(CONFIG))
    ap.add_argument("--ablation", action="store_true",
                    help="also refit with one effect removed at a time (≈ 30 s)")
    ap.add_argument("--before", action="store_true",
                    help="also the BEFORE tables: bmw_i3_elevation_grade.json, elevation grade "
                         "only (accelerometer ignored)")
    args = ap.parse_args(argv)
    root = Path(args.data_dir) if args.data_dir else data_root()
    if root is None or not (root / BMW_FOLDER).is_dir():
        print("data absent: set POWERCTL_DATA or --data-dir (folder with bmw-i3-real-driving/)")
        return 2
    cfg = Path(args.config_dir)
    base = load_vehicle_parameters(cfg / "bmw_i3_baseline.json")
    best = load_vehicle_parameters(cfg / "bmw_i3.json")
    cell = load_cell_parameters(cfg / "bmw_i3_pack_ecm.json")
    n_series = int(cell.provenance.get("n_series", 96))
    folder = root / BMW_FOLDER
    for group, names in (("fit", FIT_TRIPS), ("validation", VALIDATION_TRIPS)):
        loaded = load_checked([str(folder / f"{n}.csv") for n in names])
        if group == "fit":
            print("## Data quality (fit trips)\n")
        else:
            print("## Data quality (validation trips)\n")
        print("```")
        for _, _, q in loaded:
            print(q.text())
        print("```\n")
        tables: dict[str, list[TripMetrics]] = {"baseline": [], "best": [], "global": []}
        volt = []
        for trip, sig, _ in loaded:
            tables["baseline"].append(evaluate_trip(base, trip, sig)[0])
            tables["best"].append(evaluate_trip(best, trip, sig)[0])
            power = modelled_battery_power_w(cell, trip, n_series)
            tables["global"].append(evaluate_trip(best, trip, sig, battery_power_w=power)[0])
            volt.append((trip.name, pack_voltage_rmse_v(cell, trip, n_series, sig.valid)))
        for key, title in (("baseline", "baseline (Falai et al. 2022: flat road, no aux, one η)"),
                           ("best", "best model (grade, aux + base load, regen η, T road load)"),
                           ("global", "global model (current → pack ECM → power → best model)")):
            print(f"### {group} trips — {title}\n")
            print(markdown_table(tables[key]) + "\n")
        print(f"### {group} trips — pack ECM voltage RMSE (V)\n")
        print(" ".join(f"{n}: {v:.2f}" for n, v in volt) + "\n")
    if args.before:
        old = load_vehicle_parameters(cfg / "bmw_i3_elevation_grade.json")
        for group, names in (("fit", FIT_TRIPS), ("validation", VALIDATION_TRIPS)):
            loaded = load_checked([str(folder / f"{n}.csv") for n in names],
                                  use_accelerometer=False)
            rows = [evaluate_trip(old, t, s)[0] for t, s, _ in loaded]
            print(f"### {group} trips — BEFORE: previous best model, elevation grade only\n")
            print(markdown_table(rows) + "\n")
    if args.ablation:
        print(ablation(folder))
    return 0


def ablation(folder: Path) -> str:
    """Refit the full model with one effect removed at a time; validation summary per variant,
    with the mean signed distance error of summer (A) and winter (B) trips (the seasonal bias)."""
    from dataclasses import replace

    from sim_harness.vehicle.evaluate import evaluate_trip
    from sim_harness.vehicle.pipeline import (
        FULL_REFINED,
        fit_loaded,
        load_checked,
        start_parameters,
    )

    fit = load_checked([str(folder / f"{n}.csv") for n in FIT_TRIPS])
    val = load_checked([str(folder / f"{n}.csv") for n in VALIDATION_TRIPS])
    full = start_parameters("full", 1270.0, "ablation")
    no_t = [k for k in FULL_REFINED if k != "rolling_temp_coeff_per_k"]
    variants = [
        ("full (best)", full, FULL_REFINED, True),
        ("− temperature road load", replace(full, air_density_temperature=False), no_t, False),
        ("− grade", replace(full, use_grade=False), FULL_REFINED, True),
        ("− logged aux (base load kept)", replace(full, use_aux=False), FULL_REFINED, True),
        ("− regen efficiency (one η)", replace(full, regen_efficiency=None),
         [k for k in FULL_REFINED if k != "regen_efficiency"], True),
        ("aux + base only (flat, one η, no T)", replace(
            full, use_grade=False, regen_efficiency=None, air_density_temperature=False),
         [k for k in no_t if k != "regen_efficiency"], False),
    ]
    out = ["| variant | mean \\|dist err\\| (%) | max \\|dist err\\| (%) | mean RMSE (m/s) | "
           "summer mean dist err (%) | winter mean dist err (%) |",
           "|---|---:|---:|---:|---:|---:|"]
    for label, start, refine, temp in variants:
        params, _ = fit_loaded(fit, start, refine, fit_temperature=temp, fit_base=True)
        rows = [evaluate_trip(params, t, s)[0] for t, s, _ in val]
        err = [r.distance_error_pct for r in rows]
        summer = [e for r, e in zip(rows, err, strict=True) if r.file.startswith("TripA")]
        winter = [e for r, e in zip(rows, err, strict=True) if r.file.startswith("TripB")]
        out.append(f"| {label} | {sum(abs(e) for e in err) / len(err):.2f} | "
                   f"{max(abs(e) for e in err):.2f} | "
                   f"{sum(r.speed_rmse_mps for r in rows) / len(rows):.3f} | "
                   f"{sum(summer) / len(summer):+.2f} | {sum(winter) / len(winter):+.2f} |")
    return "\n".join(["### Ablation (validation trips)\n", *out])


if __name__ == "__main__":
    raise SystemExit(main())
