"""Synthetic trips from a known parameter set driven by a power schedule (tests, demos)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controller.vehicle.params import VehicleParameters
from sim_harness.vehicle.dynamics import LongitudinalModel, battery_power_for_wheel_w
from sim_harness.vehicle.trip import Trip

TRUE = VehicleParameters(
    name="synthetic", mass_kg=1200.0, rotating_mass_kg=40.0, road_load_a_n=150.0,
    road_load_b_n_per_mps=0.0, road_load_c_n_per_mps2=0.40, drive_efficiency=0.85)

TRUE_FULL = replace(TRUE, regen_efficiency=0.75, aux_base_power_w=400.0, use_grade=True,
                    use_aux=True)

MAX_TRACTION_N = 3000.0

#: (duration s, wheel power W or None for coasting, brake hold?)
SCHEDULE = [(20, 0.0, True), (12, 40e3, False), (25, 15e3, False), (30, None, False),
            (10, 35e3, False), (20, 20e3, False), (8, -15e3, False), (40, None, False),
            (15, 45e3, False), (30, 25e3, False), (6, -20e3, False), (35, None, False),
            (20, 0.0, True)]


def synthetic_trip(params: VehicleParameters = TRUE, repeats: int = 3, dt_s: float = 0.1,
                   aux_w: float = 0.0, grade_sin: float = 0.0) -> Trip:
    """Drive ``params`` through SCHEDULE; battery power is what the model needs for the wheel
    power (coasting: zero wheel power; standstill: the car is held)."""
    model = LongitudinalModel(params, 0.0)
    t: list[float] = []
    v: list[float] = []
    p: list[float] = []
    z: list[float] = []
    aux: list[float] = []
    time = 0.0
    height = 100.0
    for _ in range(repeats):
        for duration, wheel_w, hold in SCHEDULE:
            for _k in range(round(duration / dt_s)):
                w = 0.0 if wheel_w is None else wheel_w
                # tyre-limited launch: at most MAX_TRACTION_N at the wheels
                w = min(w, MAX_TRACTION_N * (model.speed_mps + 0.2))
                if hold:
                    w = 0.0
                aux_k = aux_w * (1.0 + 0.1 * np.sin(0.003 * len(t)))  # a slowly varying load
                batt = battery_power_for_wheel_w(params, w, aux_k)
                aux.append(aux_k)
                t.append(time)
                v.append(model.speed_mps)
                p.append(batt)
                z.append(height)
                height += model.speed_mps * dt_s * grade_sin
                model.step(dt_s, batt, aux_k, grade_sin, 20.0, hold=hold)
                time += dt_s
    time_s = np.array(t)
    # logged channels are never frozen: a small deterministic ripple on voltage and current
    # (zero-mean, so battery power keeps its value on average)
    ripple = 0.02 * np.sin(np.arange(time_s.size) * 2.3)
    voltage = 350.0 + ripple
    current = np.array(p) / voltage + ripple
    return Trip(file="synthetic.csv", time_s=time_s, speed_mps=np.array(v), voltage_v=voltage,
                current_a=current, elevation_m=np.array(z),
                aux_power_w=np.array(aux),
                ambient_temp_c=np.full(time_s.size, 20.0))
