"""Load → check/repair → fit or score: what ``powerctl fit vehicle`` / ``validate vehicle`` run."""

from __future__ import annotations

import datetime as _dt
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.errors import InputError
from controller.vehicle.params import VehicleParameters
from sim_harness.datasets.registry import sha256_of
from sim_harness.progress import note, track
from sim_harness.vehicle.evaluate import evaluate_trip
from sim_harness.vehicle.identify import identify, refine_energy
from sim_harness.vehicle.metrics import TripMetrics
from sim_harness.vehicle.quality import QualityReport
from sim_harness.vehicle.records import load_checked_trip
from sim_harness.vehicle.signals import TripSignals
from sim_harness.vehicle.trip import Trip

MODELS = ("baseline", "full")

#: What the full model frees in the windowed refinement (stage 4).
FULL_REFINED = ["road_load_a_n", "road_load_c_n_per_mps2", "rolling_temp_coeff_per_k",
                "rotating_mass_kg", "drive_efficiency", "regen_efficiency", "aux_base_power_w"]


def load_checked(paths: list[str], use_accelerometer: bool = True
                 ) -> list[tuple[Trip, TripSignals, QualityReport]]:
    """Each file through the one trip loader (``records.load_checked_trip``: unit checks,
    data-quality checks and repair, signals)."""
    return [load_checked_trip(path, use_accelerometer)
            for path in track(paths, desc="loading trips", unit=" trip")]


def start_parameters(model: str, mass_kg: float, name: str) -> VehicleParameters:
    """Initial guess and model switches: ``baseline`` is Falai et al.'s (2022) model (flat road, no
    auxiliaries, one efficiency); ``full`` adds grade, auxiliaries + base load, a regeneration
    efficiency and the temperature-dependent road load."""
    if model not in MODELS:
        raise InputError(f"--model {model!r}: expected one of {', '.join(MODELS)}")
    if not mass_kg > 0:
        raise InputError(f"--mass-kg {mass_kg}: expected a positive mass in kg")
    base = VehicleParameters(
        name=name, mass_kg=mass_kg, rotating_mass_kg=0.0, road_load_a_n=0.01 * mass_kg * 9.81,
        road_load_b_n_per_mps=0.0, road_load_c_n_per_mps2=0.4, drive_efficiency=0.85)
    if model == "full":
        base = replace(base, regen_efficiency=0.8, use_grade=True, use_aux=True,
                       air_density_temperature=True, aux_base_power_w=300.0)
    return base


def fit_loaded(loaded: list[tuple[Trip, TripSignals, QualityReport]], start: VehicleParameters,
               refine: list[str] | None, fit_temperature: bool, fit_base: bool
               ) -> tuple[VehicleParameters, dict[str, Any]]:
    """The procedure of Falai et al. (2022), §2.4.2, from ``start``, then (``refine`` not None)
    the windowed refinement."""
    sigs = [s for _, s, _ in loaded]
    note(f"fit vehicle: coast-down and energy fit on {len(sigs)} trip(s) ...")
    params, info = identify(sigs, start, fit_temperature=fit_temperature, fit_base=fit_base)
    if refine:
        note(f"fit vehicle: windowed refinement of {len(refine)} parameters ...")
        params, info_ref = refine_energy(params, sigs, refine)
        info["refinement"] = info_ref
    return params, info


def fit_vehicle(paths: list[str], mass_kg: float, model: str = "full",
                name: str = "vehicle") -> tuple[VehicleParameters, list[QualityReport]]:
    """Identify the vehicle model on ``paths``; parameters carry their provenance."""
    loaded = load_checked(paths)
    start = start_parameters(model, mass_kg, name)
    temps = [float(np.mean(t.ambient_temp_c)) for t, _, _ in loaded if t.ambient_temp_c is not None]
    if temps:
        # the reference temperature is the fit trips' mean: trips without an ambient temperature
        # are scored at it (the fleet-average road load)
        start = replace(start, reference_temp_c=round(sum(temps) / len(temps), 1))
    full = model == "full"
    params, info = fit_loaded(loaded, start, FULL_REFINED if full else None,
                              fit_temperature=full, fit_base=full)
    method = ("Falai et al. 2022, §2.4.2: eq. 20 on coastdown phases (A, C; B = 0), eq. 21 "
              "(m_r, η_b2r), "
              "iterated until m_r settles; scipy least_squares(method='trf')")
    if full:
        method += ("; then eq. 21 integrated over 10 s windows with all of "
                   + ", ".join(FULL_REFINED) + " free (least_squares trf)")
    rows = [evaluate_trip(params, t, s)[0]
            for t, s, _ in track(loaded, desc="scoring fit trips", unit=" trip")]
    provenance: dict[str, Any] = {
        "source": "powerctl fit vehicle",
        "model": model,
        "method": method,
        "mass_kg_given": mass_kg,
        "grade_rule": ("sin α from elevation over distance (300 m window); on samples whose "
                       "elevation is frozen (≥ 60 s) or a straight-line fill (30 s windows within "
                       "0.016 m of a line) and where the record has a longitudinal accelerometer: "
                       "(a_x − dv/dt)/g smoothed over 100 m (sim_harness/vehicle/signals.py)"),
        "fit_files": [{"file": Path(t.file).name, "sha256": sha256_of(t.file)}
                      for t, _, _ in loaded],
        "fit_info": info,
        "fit_metrics": [r.to_dict() for r in rows],
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    return replace(params, provenance=provenance), [q for _, _, q in loaded]


def add_validation(params: VehicleParameters, paths: list[str]) -> VehicleParameters:
    """Score ``params`` on held-out ``paths`` and record files, sha256 and metrics in provenance."""
    rows = validate_vehicle(params, paths)
    prov = dict(params.provenance)
    prov["validation_files"] = [{"file": Path(p).name, "sha256": sha256_of(p)} for p in paths]
    prov["validation_metrics"] = [r.to_dict() for r in rows]
    n = len(rows)
    prov["validation_summary"] = {
        "mean_abs_distance_error_pct": sum(abs(r.distance_error_pct) for r in rows) / n,
        "max_abs_distance_error_pct": max(abs(r.distance_error_pct) for r in rows),
        "mean_speed_rmse_mps": sum(r.speed_rmse_mps for r in rows) / n,
        "mean_r2": sum(r.r2 for r in rows) / n,
    }
    return replace(params, provenance=prov)


def validate_vehicle(params: VehicleParameters, paths: list[str]) -> list[TripMetrics]:
    """One Table 12–14 row per file."""
    return [evaluate_trip(params, t, s)[0]
            for t, s, _ in track(load_checked(paths), desc="scoring trips", unit=" trip")]


def format_table(rows: list[TripMetrics]) -> str:
    """Falai et al.'s (2022) table layout (Tables 12–14) plus the energy error and a mean row."""
    head = (f"{'Trip':<10} {'RMSE (m/s)':>10} {'R²':>6} {'Dist. meas (km)':>15} "
            f"{'Dist. model (km)':>16} {'Dist. err (%)':>13} {'Energy err (%)':>14}")
    lines = [head]
    for r in rows:
        lines.append(f"{r.file:<10} {r.speed_rmse_mps:10.3f} {r.r2:6.3f} "
                     f"{r.distance_measured_km:15.2f} {r.distance_model_km:16.2f} "
                     f"{r.distance_error_pct:+13.2f} {r.energy_error_pct:+14.2f}")
    if rows:
        n = len(rows)
        lines.append(
            f"{'mean |.|':<10} {sum(r.speed_rmse_mps for r in rows) / n:10.3f} "
            f"{sum(r.r2 for r in rows) / n:6.3f} {'':>15} {'':>16} "
            f"{sum(abs(r.distance_error_pct) for r in rows) / n:13.2f} "
            f"{sum(abs(r.energy_error_pct) for r in rows) / n:14.2f}")
    return "\n".join(lines)
