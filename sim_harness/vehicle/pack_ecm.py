"""Pack-level ECM of a vehicle identified on its own driving records, for Falai et al.'s (2022)
global model (§3.3: measured current → battery model → power → vehicle model).

One representative cell of an ``n_series``×1 pack (the BMW i3: 96s1p, 60 Ah cells): cell voltage
= pack voltage / n_series, 1RC, OCV over SoC (monotone, 0.1 grid), R0 and R1 over battery
temperature (two columns), one τ, one capacity. Initial SoC from the BMS SoC channel when the
record has one, else from the OCV at the first sample's voltage. Fit: least_squares(method="trf")
on the cell voltage of the fit trips, using ``controller.battery.ecm.simulate`` (the model the car
runs).
"""

from __future__ import annotations

import datetime as _dt
from typing import Any

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D
from controller.errors import DataError
from sim_harness.vehicle.signals import TripSignals
from sim_harness.vehicle.trip import FloatArray, Trip

SOC_GRID = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
TEMP_GRID_C = [5.0, 30.0]
#: the fit runs on 1 s block averages (10 samples at 0.1 s) to keep it fast
FIT_BLOCK = 10
DEFAULT_BATTERY_TEMP_C = 20.0


def _battery_temp(trip: Trip) -> FloatArray:
    t = trip.channels.get("battery_temp_c")
    return np.full(trip.n, DEFAULT_BATTERY_TEMP_C) if t is None else t


def initial_soc(params: CellParameters, trip: Trip, n_series: int) -> float:
    """BMS SoC at the first sample, else the SoC whose OCV equals the first cell voltage."""
    soc = trip.channels.get("soc_bms_pct")
    if soc is not None:
        return float(np.clip(soc[0] / 100.0, 0.0, 1.0))
    temp = float(_battery_temp(trip)[0])
    v_cell = float(np.mean(trip.voltage_v[: min(10, trip.n)])) / n_series
    grid = np.linspace(0.0, 1.0, 201)
    ocv = params.ocv_v.evaluate(grid, np.full(grid.size, temp))
    return float(np.interp(v_cell, ocv, grid))


def _build(x: np.ndarray, name: str, provenance: dict[str, Any]) -> CellParameters:
    n_ocv = len(SOC_GRID)
    ocv = x[0] + np.concatenate(([0.0], np.cumsum(x[1:n_ocv])))
    k = n_ocv
    r0 = x[k:k + 2]
    r1 = x[k + 2:k + 4]
    tau = x[k + 4]
    cap = x[k + 5]
    ones = np.ones((n_ocv, 1))
    return CellParameters(
        name=name, chemistry="NMC (BMW i3 60 Ah cell)", n_rc=1,
        capacity_ah=Table1D([25.0], [float(cap)]),
        ocv_v=Table2D(SOC_GRID, [25.0], ocv.reshape(-1, 1)),
        r0_ohm=Table2D(SOC_GRID, TEMP_GRID_C, ones * r0[None, :]),
        r_rc_ohm=(Table2D(SOC_GRID, TEMP_GRID_C, ones * r1[None, :]),),
        tau_rc_s=(Table2D(SOC_GRID, [25.0], np.full((n_ocv, 1), float(tau))),),
        voltage_min_v=2.5, voltage_max_v=4.2, max_discharge_current_a=400.0,
        max_charge_current_a=200.0, provenance=provenance)


def fit_pack_ecm(trips: list[tuple[Trip, TripSignals]], n_series: int,
                 name: str = "pack ECM") -> tuple[CellParameters, dict[str, Any]]:
    """Identify the representative cell on ``trips`` (cell voltage RMSE minimised)."""
    from scipy.optimize import least_squares

    if not trips:
        raise DataError("pack ECM fit: no trips given")
    data = []
    for trip, sig in trips:
        if "soc_bms_pct" not in trip.channels:
            raise DataError(f"pack ECM fit: {trip.file} has no BMS SoC channel, expected one")
        m = (trip.n // FIT_BLOCK) * FIT_BLOCK

        def block(x: FloatArray, m: int = m) -> FloatArray:
            return np.asarray(x[:m].reshape(-1, FIT_BLOCK).mean(axis=1), dtype=float)

        time_b = trip.time_s[FIT_BLOCK - 1:m:FIT_BLOCK]
        valid_b = block((sig.valid > 0.5).astype(float)) > 0.999
        data.append((time_b, block(trip.current_a), valid_b, block(trip.voltage_v) / n_series,
                     block(_battery_temp(trip)), float(trip.channels["soc_bms_pct"][0] / 100.0)))
    n_ocv = len(SOC_GRID)
    x0 = np.concatenate(([3.3], np.full(n_ocv - 1, 0.09), [1.5e-3, 1.0e-3], [1.0e-3, 0.7e-3],
                         [30.0], [60.0]))
    lo = np.concatenate(([2.5], np.zeros(n_ocv - 1), [1e-5] * 4, [1.0], [30.0]))
    hi = np.concatenate(([4.0], np.full(n_ocv - 1, 0.5), [0.02] * 4, [600.0], [90.0]))
    prov0 = {"source": "sim_harness.vehicle.pack_ecm", "method": "fit in progress"}

    def residual(x: np.ndarray) -> np.ndarray:
        p = _build(x, name, prov0)
        out = []
        for time_b, current_b, valid_b, v_cell, temp, soc0 in data:
            sim = simulate(p, time_b, current_b, temp, soc0)
            out.append((sim.voltage_v - v_cell)[valid_b])
        return np.concatenate(out)

    sol = least_squares(residual, x0, bounds=(lo, hi), method="trf", x_scale="jac",
                        max_nfev=200)
    rms_mv = float(np.sqrt(np.mean(sol.fun**2)) * 1000.0)
    info = {"cell_voltage_rms_mv": rms_mv, "nfev": int(sol.nfev)}
    from sim_harness.datasets.registry import sha256_of

    provenance = {
        "source": "sim_harness.vehicle.pack_ecm.fit_pack_ecm",
        "method": (f"1RC cell of a {n_series}s1p pack: monotone OCV on SoC grid {SOC_GRID}, "
                   "R0/R1 over battery "
                   f"temperature {TEMP_GRID_C} °C, one τ and capacity; initial SoC from the BMS; "
                   "least_squares(method='trf') on cell voltage (1 s block means)"),
        "n_series": n_series,
        "fit_files": [{"file": t.name, "sha256": sha256_of(t.file)} for t, _ in trips],
        "fit_cell_voltage_rms_mv": rms_mv,
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    return _build(sol.x, name, provenance), info


def modelled_battery_power_w(params: CellParameters, trip: Trip, n_series: int) -> FloatArray:
    """Global model input: V_model(I_measured) · I_measured [W] (pack level)."""
    soc0 = initial_soc(params, trip, n_series)
    sim = simulate(params, trip.time_s, trip.current_a, _battery_temp(trip), soc0)
    return np.asarray(sim.voltage_v * n_series * trip.current_a, dtype=float)


def pack_voltage_rmse_v(params: CellParameters, trip: Trip, n_series: int,
                        valid: FloatArray) -> float:
    """RMSE of the modelled pack voltage against the record [V]."""
    soc0 = initial_soc(params, trip, n_series)
    sim = simulate(params, trip.time_s, trip.current_a, _battery_temp(trip), soc0)
    err = (sim.voltage_v * n_series - trip.voltage_v)[valid > 0.5]
    return float(np.sqrt(np.mean(err**2)))


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_harness.vehicle.pack_ecm --data FILE... --series N --out FILE``."""
    import argparse
    import sys

    from controller.battery.params import save_cell_parameters
    from controller.errors import InputError
    from sim_harness.vehicle.pipeline import load_checked

    ap = argparse.ArgumentParser(description="identify a pack-level ECM on a car's own trips")
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--series", type=int, default=96)
    ap.add_argument("--name", default="pack ECM")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        loaded = load_checked(list(args.data))
        params, info = fit_pack_ecm([(t, s) for t, s, _ in loaded], args.series, args.name)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    save_cell_parameters(params, args.out)
    print(f"cell voltage RMS {info['cell_voltage_rms_mv']:.1f} mV "
          f"(pack {info['cell_voltage_rms_mv'] * args.series / 1000:.2f} V); wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
