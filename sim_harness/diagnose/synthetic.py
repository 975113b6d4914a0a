"""Synthetic records with undeclared effects, for testing the residual loop.

``battery_records`` draws a drive-like current profile (rest at the start, then random pulses of
discharge and regeneration), runs the project's ECM (``controller.battery.simulate``) with a
richer *true* cell — a 1RC cell plus the hidden effects — and returns measured records with
voltage noise and quantisation, current noise and quantisation (the current the loop sees is the
*sensor's*, so sensor effects apply there), temperature quantisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.extensions import CellExtensions
from controller.battery.params import CellParameters
from controller.battery.tables import Table2D
from sim_harness.diagnose.battery import CellData
from sim_harness.diagnose.core import FloatArray
from sim_harness.vehicle.trip import Trip

if TYPE_CHECKING:
    from sim_harness.diagnose.thermal import MotorSetup, ThermalData

CAPACITY_AH = 3.0
SOC_GRID = np.linspace(0.0, 1.0, 21)
TRUE_BASE = {"r0_ohm": 0.025, "r1_ohm": 0.015, "tau1_s": 40.0}

#: hidden effect → true parameter values
HIDDEN: dict[str, dict[str, float]] = {
    "ocv_hysteresis": {"hysteresis_v": 0.02, "hysteresis_rate": 60.0},
    "temperature_dependence": {"r_activation_k": 3500.0},
    "second_rc": {"r2_ohm": 0.012, "tau2_s": 3.0},
    "slow_diffusion": {"r_slow_ohm": 0.02, "tau_slow_s": 3000.0},
    "current_dependent_resistance": {"ct_voltage_v": 0.05},
    "charge_direction_resistance": {"charge_r0_ratio": 0.4},
    "ocv_temperature": {"docv_dt_v_per_k": 0.0008},
    "current_sensor_offset": {"current_offset_a": 0.15},
    "current_sensor_gain": {"current_gain": 1.08},
    "capacity_error": {"capacity_factor": 0.88},
    "ocv_offset": {"ocv_offset_v": 0.025},
    "surface_concentration": {"surface_drop_s": 250.0, "surface_tau_s": 40.0},
    "current_lag": {"current_lag_s": 0.8},
    "charge_direction_ramp": {"charge_r0_ratio_empty": 0.3},
}
#: Start SoC of CAL and VAL when one of these effects is hidden (it acts near empty only).
LOW_START_SOC: dict[str, tuple[float, float]] = {"charge_direction_ramp": (0.3, 0.28)}


def ocv_curve(soc: FloatArray) -> FloatArray:
    """A monotonic Li-ion-like OCV [V] over SoC fraction."""
    return np.asarray(3.45 + 0.65 * soc + 0.12 * np.tanh((soc - 0.1) / 0.08) + 0.05 * soc**2
                      + 0.04 * np.tanh((soc - 0.6) / 0.04))


def current_profile(rng: np.random.Generator, duration_s: float,
                    dt_s: float = 1.0) -> tuple[FloatArray, FloatArray]:
    """(time, true current) — 120 s rest, then pulses (−1.5…3 C), some rests; discharge +."""
    t = np.arange(0.0, duration_s, dt_s)
    i = np.zeros(t.size)
    k = int(120.0 / dt_s)
    while k < t.size:
        n = int(rng.uniform(5.0, 60.0) / dt_s)
        u = rng.uniform()
        if u < 0.2:
            level = 0.0
        elif u < 0.4:
            level = -rng.uniform(0.2, 1.5)
        else:
            level = rng.uniform(0.2, 2.5)
        i[k:k + n] = level * CAPACITY_AH
        k += n
    return t, i


def temperature_profile(rng: np.random.Generator, t: FloatArray) -> FloatArray:
    """Cell temperature [°C] swinging 25 ± 10 °C over the record."""
    phase = rng.uniform(0.0, 2 * np.pi)
    return np.asarray(25.0 + 10.0 * np.sin(2 * np.pi * t / t[-1] * 1.3 + phase))


def true_cell(hidden: dict[str, dict[str, float]]) -> tuple[CellParameters, dict[str, float]]:
    """The richer cell and the sensor/capacity facts: built with the loop's own structure
    builder, so the true model is exactly an element of the library."""
    from sim_harness.diagnose.battery import BatteryProblem

    values = dict(TRUE_BASE)
    for d in hidden.values():
        values.update(d)
    dummy = _dummy_data()
    prob = BatteryProblem(dummy, dummy, SOC_GRID, ocv_curve(SOC_GRID), CAPACITY_AH)
    prob.t_ref_c = 25.0
    prob._ocv0 = Table2D(SOC_GRID, [25.0], ocv_curve(SOC_GRID).reshape(-1, 1))
    params = prob.build(tuple(hidden), values)
    return params, values


def _dummy_data() -> CellData:
    t = np.arange(3.0)
    z = np.zeros(3)
    return CellData("dummy", t, z, z + 3.7, z + 25.0, np.ones(3, dtype=bool))


@dataclass
class SyntheticPair:
    """CAL and VAL records plus the truth."""

    cal: CellData
    val: CellData
    truth: CellParameters


def battery_record(rng: np.random.Generator, params: CellParameters, duration_s: float,
                   soc0: float, name: str) -> CellData:
    """One measured record from the true cell (noise, quantisation)."""
    t, i_true = current_profile(rng, duration_s)
    temp = temperature_profile(rng, t)
    ext = params.extensions or CellExtensions()
    # the sensor reads i_meas with gain·i_meas + offset = i_true (what the cell carries)
    i_meas = (i_true - ext.current_offset_a) / ext.current_gain
    sim = simulate(params, t, i_meas, temp, soc0)
    v = sim.voltage_v + rng.normal(0.0, 1.5e-3, t.size)
    v = np.round(v / 1e-3) * 1e-3
    i_obs = np.round((i_meas + rng.normal(0.0, 5e-3, t.size)) / 0.01) * 0.01
    temp_obs = np.round(temp, 1)
    return CellData(name, t, i_obs, v, temp_obs, np.ones(t.size, dtype=bool))


def battery_pair(seed: int, hidden: tuple[str, ...], duration_s: float = 1600.0) -> SyntheticPair:
    """CAL and VAL from the same true cell with different profiles and start SoC."""
    rng = np.random.default_rng(seed)
    params, _ = true_cell({e: HIDDEN[e] for e in hidden})
    soc_cal, soc_val = next((LOW_START_SOC[e] for e in hidden if e in LOW_START_SOC),
                            (0.85, 0.8))
    cal = battery_record(rng, params, duration_s, soc_cal, "cal")
    val = battery_record(rng, params, duration_s, soc_val, "val")
    return SyntheticPair(cal, val, params)


def ocv_table() -> tuple[FloatArray, FloatArray]:
    """(soc, ocv_v) of the generator's OCV."""
    return SOC_GRID.copy(), ocv_curve(SOC_GRID)




# ----------------------------------------------------------------------------- vehicle
VEHICLE_TRUE = {"mass_kg": 1500.0, "rotating_mass_kg": 40.0, "road_load_a_n": 150.0,
                "road_load_b_n_per_mps": 0.0, "road_load_c_n_per_mps2": 0.35,
                "drive_efficiency": 0.85}
VEHICLE_HIDDEN: dict[str, dict[str, object]] = {
    "road_grade": {"use_grade": True},
    "auxiliary_load": {"use_aux": True, "aux_base_power_w": 300.0},
    "regen_efficiency": {"regen_efficiency": 0.45},
    "speed_dependent_loss": {"road_load_b_n_per_mps": 45.0},
}
REGEN_LIMIT_W = 40000.0


def speed_profile(rng: np.random.Generator, duration_s: float, dt_s: float) -> FloatArray:
    """Urban/extra-urban speed [m/s]: accelerate, cruise, brake, sometimes stop."""
    n = int(duration_s / dt_s)
    v = np.zeros(n)
    k, cur = int(5.0 / dt_s), 0.0
    while k < n:
        target = 0.0 if rng.uniform() < 0.25 else rng.uniform(6.0, 25.0)
        rate = rng.uniform(0.5, 1.5) if target > cur else -rng.uniform(0.5, 2.0)
        while k < n and (cur - target) * np.sign(rate) < 0.0:
            cur = min(cur + rate * dt_s, target) if rate > 0 else max(cur + rate * dt_s, target)
            v[k] = cur
            k += 1
        hold = rng.uniform(10.0, 30.0) if target == 0.0 else rng.uniform(20.0, 90.0)
        m = int(hold / dt_s)
        wobble = 0.0 if target == 0.0 else 0.8
        seg = cur + wobble * np.sin(np.arange(m) * dt_s * 2 * np.pi / rng.uniform(15.0, 40.0))
        v[k:k + m] = np.maximum(seg[: max(0, min(m, n - k))], 0.0)
        k += m
        cur = float(v[min(k, n) - 1])
    kernel = np.ones(int(2.0 / dt_s)) / int(2.0 / dt_s)
    return np.asarray(np.maximum(np.convolve(v, kernel, mode="same"), 0.0))


def vehicle_trip(rng: np.random.Generator, hidden: tuple[str, ...], duration_s: float,
                 name: str, dt_s: float = 0.5) -> Trip:
    """A generic trip whose battery power drives the true vehicle along the speed profile."""
    from controller.vehicle.params import VehicleParameters
    from sim_harness.vehicle.dynamics import battery_power_for_wheel_w, grade_force_n
    from sim_harness.vehicle.dynamics import road_load_force_n as f_road

    kw: dict[str, object] = dict(VEHICLE_TRUE)
    for e in hidden:
        kw.update(VEHICLE_HIDDEN[e])
    truth = VehicleParameters(name="truth", **kw)  # type: ignore[arg-type]
    v = speed_profile(rng, duration_s, dt_s)
    t = np.asarray(np.arange(v.size) * dt_s, dtype=np.float64)
    a = np.gradient(v, dt_s)
    s = np.cumsum(v) * dt_s
    if "road_grade" in hidden:
        phase = rng.uniform(0, 2 * np.pi)
        elev = 200.0 + 25.0 * np.sin(2 * np.pi * s / 1500.0 + phase) + 8.0 * np.sin(
            2 * np.pi * s / 500.0)
    else:
        elev = np.full(v.size, 200.0)
    from sim_harness.vehicle.signals import grade_from_elevation

    grade = grade_from_elevation(t, v, elev)
    aux = np.zeros(v.size)
    if "auxiliary_load" in hidden:
        level = rng.uniform(1000.0, 3000.0)
        aux = level * (1.0 + 0.5 * np.sign(np.sin(2 * np.pi * t / rng.uniform(200.0, 400.0))))
        aux = np.maximum(aux + np.cumsum(rng.normal(0.0, 20.0, v.size)) * 0.1
                         + rng.normal(0.0, 30.0, v.size), 0.0)
    p_wheel = (truth.equivalent_mass_kg * v * a
               + v * (f_road(truth, v, 20.0) + grade_force_n(truth, grade)))
    p_wheel = np.where(v < 0.3, 0.0, np.maximum(p_wheel, -REGEN_LIMIT_W))
    p_batt = np.array([battery_power_for_wheel_w(truth, float(pw), float(x))
                       for pw, x in zip(p_wheel, aux, strict=True)])
    volt = 360.0 - 0.03 * p_batt / 360.0 + rng.normal(0.0, 0.2, v.size)
    cur = p_batt / volt + rng.normal(0.0, 0.3, v.size)
    v_meas = np.maximum(np.round((v + rng.normal(0.0, 0.03, v.size)) / 0.01) * 0.01, 0.0)
    return Trip(file=f"{name}.csv", time_s=t, speed_mps=v_meas, voltage_v=np.round(volt, 2),
                current_a=np.round(cur, 2), elevation_m=np.round(elev, 1),
                aux_power_w=np.round(aux, 0), source_format="generic")


# ----------------------------------------------------------------------------- thermal
THERMAL_TRUE = {"convection_scale": 1.4, "capacitance_scale": 1.2}
THERMAL_HIDDEN: dict[str, dict[str, float]] = {
    "iron_loss": {"k_h_w_per_hz": 0.15, "k_e_w_per_hz2": 2.0e-4},
    "ac_copper_loss": {"k_ac_per_hz2": 2.0e-6},
    "coolant_coupling": {"contact_scale": 8.0},
    "ambient_exchange": {"ambient_g_w_k": 8.0, "ambient_temp_c": 20.0},
}


def thermal_pair(seed: int, hidden: tuple[str, ...], config: str,
                 duration_s: float = 1600.0) -> tuple[MotorSetup, ThermalData, ThermalData]:
    """(setup, CAL, VAL) thermal logs from the true structure (noise 0.1 K, 0.1 K steps)."""
    from sim_harness.diagnose.thermal import ThermalData, ThermalProblem, motor_setup
    from sim_harness.thermal.reference import endurance_profile

    setup = motor_setup(config)
    values = dict(THERMAL_TRUE)
    for e in hidden:
        values.update(THERMAL_HIDDEN[e])
    rng = np.random.default_rng(seed)
    out = []
    for k, scale in enumerate((1.0, 0.75)):
        prof = endurance_profile(duration_s=duration_s, dt_s=2.0, seed=seed * 10 + k,
                                 current_scale=scale, coolant_start_c=25.0 + 5.0 * k)
        blank = ThermalData("x", prof["time_s"], prof["i_rms_a"], prof["speed_rpm"],
                            prof["coolant_c"], np.full(prof["time_s"].size, 25.0 + 5.0 * k))
        prob = ThermalProblem(blank, blank, setup)
        temp = prob.simulate(tuple(hidden), values, blank)
        meas = np.round((temp + rng.normal(0.0, 0.1, temp.size)) / 0.1) * 0.1
        out.append(ThermalData(f"thermal_{k}", blank.time_s, blank.i_rms_a, blank.speed_rpm,
                               blank.coolant_c, meas))
    return setup, out[0], out[1]
