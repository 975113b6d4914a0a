"""Run the controller's :class:`LongitudinalModel` over a trip, with Falai et al.'s (2022) braking
treatment.

Braking (Falai et al. 2022, §3.2: "the braking torque was derived directly from experimental data in
terms of speed and acceleration in order to ensure compliance with the overall energy balance"):
whenever the measured car is not driving (wheel power ≤ ``BRAKE_MAX_WHEEL_POWER_W``), decelerates,
and decelerates harder than road load, grade and regeneration explain, the missing force is the
friction brake,

    F_brake = max(0, −(m + m_r) a_meas − F_road(v_meas) − m g sin α + P_wheel / v_meas),

and the same force acts on the simulated car — scaled by v_model / v_measured when the model is
slower than the record (a driver brakes less when already slower), so one braking event cannot
stop the model while the record keeps rolling. At measured standstill the brakes hold the car.
Regeneration (negative wheel power) acts as the force P_wheel / v_measured, like the motor torque
it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.vehicle.params import VehicleParameters
from sim_harness.vehicle.dynamics import (
    LongitudinalModel,
    grade_force_n,
    road_load_force_n,
    wheel_power_w,
)
from sim_harness.vehicle.signals import TripSignals
from sim_harness.vehicle.trip import FloatArray

#: The driver may be braking only while the wheel power is below this (idle noise, not driving) [W]
BRAKE_MAX_WHEEL_POWER_W = 100.0
#: Below this measured speed the car is at standstill (brakes hold) [m/s].
STOP_MPS = 0.3


def brake_force_n(params: VehicleParameters, sig: TripSignals,
                  battery_power_w: FloatArray | None = None) -> FloatArray:
    """Friction-brake force [N ≥ 0] derived from the measured motion (see module docstring)."""
    p_batt = sig.battery_power_w if battery_power_w is None else battery_power_w
    v = sig.speed_mps
    p_w = wheel_power_w(params, p_batt, sig.aux_power_w)
    v_safe = np.maximum(v, STOP_MPS)
    needed = (-params.equivalent_mass_kg * sig.accel_mps2
              - road_load_force_n(params, v, sig.ambient_temp_c)
              - grade_force_n(params, sig.grade_sin) + p_w / v_safe)
    braking = (p_w <= BRAKE_MAX_WHEEL_POWER_W) & (sig.accel_mps2 < 0.0) & (v > STOP_MPS)
    out = np.where(braking, np.maximum(needed, 0.0), 0.0)
    return np.asarray(out, dtype=float)


@dataclass
class SimulationResult:
    """Simulated speed [m/s] per sample."""

    speed_mps: FloatArray


def simulate(params: VehicleParameters, sig: TripSignals, measured_speed_mps: FloatArray,
             restarts: list[int], battery_power_w: FloatArray | None = None) -> SimulationResult:
    """Speed from battery power (measured, or ``battery_power_w`` from a battery model).

    The model starts from the measured speed, restarts from it at ``restarts`` and follows the
    measured speed over invalid (excluded) samples.
    """
    p_batt = sig.battery_power_w if battery_power_w is None else battery_power_w
    brake = brake_force_n(params, sig, p_batt).tolist()
    hold = (sig.speed_mps <= STOP_MPS).tolist()
    power = p_batt.tolist()
    aux = sig.aux_power_w.tolist()
    grade = sig.grade_sin.tolist()
    amb = sig.ambient_temp_c.tolist()
    dt = sig.dt_s.tolist()
    valid = (sig.valid > 0.5).tolist()
    meas = measured_speed_mps.tolist()
    meas_s = sig.speed_mps.tolist()
    restart = set(restarts)
    n = len(power)
    out = [0.0] * n
    model = LongitudinalModel(params, meas[0])
    step = model.step
    for k in range(n):
        if k in restart or not valid[k]:
            model.speed_mps = meas[k]
        v_k = model.speed_mps
        out[k] = v_k
        f_brake = brake[k]
        if f_brake > 0.0 and v_k < meas_s[k]:
            f_brake *= v_k / meas_s[k]
        step(dt[k], power[k], aux[k], grade[k], amb[k], f_brake, hold[k],
             meas_s[k] if meas_s[k] > STOP_MPS else 0.0)
    return SimulationResult(speed_mps=np.asarray(out))
