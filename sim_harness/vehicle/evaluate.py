"""Score a parameter set on a trip: simulate speed from battery power, compute Table 12–14 rows.

Energy error (vehicle model): the battery energy the model says the measured speed profile needs
(inverse model: wheel power (m + m_r) v a + v (F_road + m g sin α) → battery power; braking beyond
the measured regeneration is friction) against the measured Σ V I T_s. For the global model the
modelled battery energy is Σ V_model I T_s instead.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controller.vehicle.params import VehicleParameters
from sim_harness.vehicle.dynamics import grade_force_n, road_load_force_n, wheel_power_w
from sim_harness.vehicle.metrics import (
    TripMetrics,
    distance_km,
    energy_kwh,
    pct_error,
    speed_metrics,
)
from sim_harness.vehicle.signals import TripSignals, trip_signals
from sim_harness.vehicle.simulate import simulate
from sim_harness.vehicle.trip import FloatArray, Trip


def inverse_battery_power_w(params: VehicleParameters, sig: TripSignals) -> FloatArray:
    """Battery power [W] the model needs to follow the measured speed profile."""
    v = sig.speed_mps
    need = (params.equivalent_mass_kg * v * sig.accel_mps2
            + v * (road_load_force_n(params, v, sig.ambient_temp_c)
                   + grade_force_n(params, sig.grade_sin)))
    measured_wheel = wheel_power_w(params, sig.battery_power_w, sig.aux_power_w)
    # braking: the model recovers at most what was measured; the rest is friction
    wheel = np.where(need >= 0.0, need, np.maximum(need, np.minimum(measured_wheel, 0.0)))
    drive = np.maximum(wheel, 0.0)
    regen_part = np.minimum(wheel, 0.0)
    eta_r = params.regen_efficiency
    net = drive / params.drive_efficiency + (regen_part * eta_r if eta_r is not None
                                             else regen_part / params.drive_efficiency)
    net = net + params.aux_base_power_w
    if params.use_aux:
        net = net + sig.aux_power_w
    return np.asarray(net, dtype=float)


def evaluate_trip(params: VehicleParameters, trip: Trip, sig: TripSignals | None = None,
                  battery_power_w: FloatArray | None = None,
                  label: str | None = None) -> tuple[TripMetrics, FloatArray]:
    """Metrics row and simulated speed. ``battery_power_w`` (global model) replaces V·I as input."""
    sig = trip_signals(trip) if sig is None else sig
    if trip.ambient_temp_c is None:
        # no ambient temperature in the record: road load at the parameters' reference temperature
        sig = replace(sig, ambient_temp_c=np.full(trip.n, params.reference_temp_c))
    sim = simulate(params, sig, trip.speed_mps, trip.restarts, battery_power_w)
    mask = sig.valid
    rmse, r2 = speed_metrics(trip.speed_mps, sim.speed_mps, mask)
    d_meas = distance_km(trip.speed_mps, sig.dt_s, mask)
    d_model = distance_km(sim.speed_mps, sig.dt_s, mask)
    e_meas = energy_kwh(sig.battery_power_w, sig.dt_s, mask)
    if battery_power_w is None:
        e_model = energy_kwh(inverse_battery_power_w(params, sig), sig.dt_s, mask)
    else:
        e_model = energy_kwh(battery_power_w, sig.dt_s, mask)
    row = TripMetrics(
        file=label or trip.name, speed_rmse_mps=rmse, r2=r2, distance_measured_km=d_meas,
        distance_model_km=d_model, distance_error_pct=pct_error(d_model, d_meas),
        energy_error_pct=pct_error(e_model, e_meas))
    return row, sim.speed_mps
