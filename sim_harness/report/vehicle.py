"""Report ``vehicle``: ``validate vehicle`` of the shipped BMW i3 parameter files on the i3 trips
(the fit and the validation split of the vehicle fit; never the hold-out trips)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim_harness.report.context import ReportContext
from sim_harness.report.data import bmw_folder

VEHICLES = Path(__file__).resolve().parents[2] / "config" / "vehicles"
MODELS = {
    "baseline": ("bmw_i3_baseline.json",
                 "baseline (Falai et al. 2022: flat road, no auxiliaries, one efficiency)"),
    "best": ("bmw_i3.json",
             "best model (grade, auxiliaries + base load, regeneration η, temperature road load)"),
    "global": ("bmw_i3.json",
               "global model (measured current → pack ECM → power → best model)"),
}
PACK_ECM = "bmw_i3_pack_ecm.json"


def vehicle_section(ctx: ReportContext) -> None:
    """Per-trip tables (Falai et al. 2022, Tables 12–14 layout) and plots."""
    from controller.battery.params import load_cell_parameters
    from controller.vehicle.params import load_vehicle_parameters
    from sim_harness.vehicle.evaluate import evaluate_trip
    from sim_harness.vehicle.metrics import TripMetrics
    from sim_harness.vehicle.pack_ecm import modelled_battery_power_w, pack_voltage_rmse_v
    from sim_harness.vehicle.pipeline import load_checked
    from sim_harness.vehicle.report import FIT_TRIPS, VALIDATION_TRIPS, markdown_table

    folder = bmw_folder(ctx)
    groups = {"fit": FIT_TRIPS, "validation": VALIDATION_TRIPS}
    if ctx.quick:
        groups = {k: v[:1] for k, v in groups.items()}
    params = {k: load_vehicle_parameters(VEHICLES / f) for k, (f, _) in MODELS.items()}
    cell = load_cell_parameters(VEHICLES / PACK_ECM)
    n_series = int(cell.provenance.get("n_series", 96))
    ctx.text(
        "Speed simulated from the measured battery power and compared with the record (Falai et"
        " al. 2022, Tables 12–14; energy error: the battery energy the model needs for the"
        " measured speed against the measured ∫V·I dt). The parameter files in"
        " `config/vehicles/` were fitted on the fit trips only (`powerctl fit vehicle`); the"
        " validation trips were never seen by the fit. Every trip goes through the data-quality"
        " checks first. Command: `powerctl validate vehicle --params"
        " config/vehicles/bmw_i3.json --data TRIP.csv ...` (global model: add `--battery"
        f" config/vehicles/{PACK_ECM}`).")
    traces: dict[str, Any] = {}
    tables: dict[str, dict[str, list[TripMetrics]]] = {}
    for group, names in groups.items():
        paths = [folder / f"{n}.csv" for n in names]
        for p in paths:
            ctx.dataset(p)
        loaded = load_checked([str(p) for p in paths])
        rows: dict[str, list[TripMetrics]] = {k: [] for k in MODELS}
        volt = []
        for trip, sig, _ in loaded:
            for key in ("baseline", "best"):
                row, speed = evaluate_trip(params[key], trip, sig)
                rows[key].append(row)
                if group == "validation" and key == "best" and not traces:
                    traces.update(name=trip.name, t=sig.dt_s, measured=trip.speed_mps,
                                  model=speed)
            power = modelled_battery_power_w(cell, trip, n_series)
            rows["global"].append(evaluate_trip(params["global"], trip, sig,
                                                battery_power_w=power)[0])
            volt.append((trip.name, pack_voltage_rmse_v(cell, trip, n_series, sig.valid)))
        tables[group] = rows
        for key, (_, title) in MODELS.items():
            ctx.heading(f"{group} trips — {title}")
            ctx.text(markdown_table(rows[key]))
        ctx.text(f"Pack ECM voltage RMSE on the {group} trips (V): "
                 + ", ".join(f"{n} {v:.2f}" for n, v in volt) + ".")
    if not ctx.quick:
        from sim_harness.vehicle.report import ablation

        ctx.text("What explains what: the full model refitted on the fit trips with one effect"
                 " removed at a time, scored on the validation trips (summer: TripA, winter:"
                 " TripB).")
        ctx.text(ablation(folder).replace("### Ablation", "## Ablation"))
    ctx.heading("Figures")
    _plots(ctx, tables["validation"], traces)


def _plots(ctx: ReportContext, rows: dict[str, Any], trace: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [r.file for r in rows["baseline"]]
    fig, ax = plt.subplots(figsize=(7, 3.4))
    x = np.arange(len(names))
    width = 0.8 / len(rows)
    for j, (key, items) in enumerate(rows.items()):
        ax.bar(x + (j - (len(rows) - 1) / 2) * width, [r.distance_error_pct for r in items],
               width, label=key)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xticks(x, names, rotation=30, fontsize=7)
    ax.set_ylabel("distance error [%]")
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    ctx.figure(fig, "distance_error.png", "distance error per validation trip and model")
    dt = np.nan_to_num(np.asarray(trace["t"], dtype=float))
    t = np.cumsum(dt) - dt[0]
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(t, trace["measured"] * 3.6, lw=0.6, label="measured")
    ax.plot(t, trace["model"] * 3.6, lw=0.6, label="best model (from battery power)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [km/h]")
    ax.set_title(f"{trace['name']} (validation trip)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    ctx.figure(fig, "speed_trace.png", f"measured and modelled speed, {trace['name']}")
