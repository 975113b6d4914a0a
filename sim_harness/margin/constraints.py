"""The two constraints of Quilici et al.'s (2026) margin study, evaluated on a (scaled) load profile
with the controller's own models:

- **SoC**: coulomb count of the pack current through the ET-17 pack model
  (``controller.battery``: cell ECM scaled to the pack, Quilici et al. (2026), eq. 6–8). The current
  follows from the battery power: I = P / V(I), V from the same ECM (two fixed-point passes from the
  recorded voltage), so a deeper sag at higher power costs more charge, as on the car.
- **Motor temperature**: the motor thermal network (``controller.thermal.model.
  MotorThermalModel``) re-run on the RMS current with the recorded coolant temperature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.params import CellParameters
from controller.thermal.lptn import ThermalNetwork
from controller.thermal.model import MotorThermalModel
from controller.thermal.params import MotorThermalParameters
from sim_harness.margin.record import FloatArray

#: fixed step of the thermal re-run [s]
THERMAL_DT_S = 0.1


@dataclass(frozen=True)
class PackSetup:
    """The pack as one equivalent cell (``controller.battery.pack.pack_parameters``)."""

    pack_params: CellParameters
    soc0_fraction: float


@dataclass(frozen=True)
class Outcome:
    """What a load profile does to the car: minimum SoC, hottest motor node, peak pack current."""

    soc_min_fraction: float
    motor_temp_max_c: float
    pack_current_peak_a: float
    energy_kwh: float


def pack_current_from_power(pack: PackSetup, time_s: FloatArray, power_w: FloatArray,
                            voltage_guess_v: FloatArray, temp_c: FloatArray) -> FloatArray:
    """I [A] with P = V(I)·I on the pack model (discharge positive), two fixed-point passes."""
    v = np.maximum(voltage_guess_v, 1.0)
    current = power_w / v
    for _ in range(2):
        res = simulate(pack.pack_params, time_s, current, temp_c, pack.soc0_fraction)
        current = power_w / np.maximum(res.voltage_v, 1.0)
    return np.asarray(current, dtype=float)


def soc_trace(pack: PackSetup, time_s: FloatArray, current_a: FloatArray,
              temp_c: FloatArray) -> FloatArray:
    """SoC fraction per sample (coulomb count inside the ECM simulation)."""
    return np.asarray(simulate(pack.pack_params, time_s, current_a, temp_c,
                               pack.soc0_fraction).soc, dtype=float)


def uniform_heat(time_s: FloatArray, dt_s: FloatArray, i_rms_a: FloatArray,
                 coolant_c: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(I_rms, coolant) on a uniform THERMAL_DT_S grid, conserving ∫I² dt (non-uniform input)."""
    edges = np.concatenate((time_s, [time_s[-1] + dt_s[-1]]))
    q = np.concatenate(([0.0], np.cumsum(i_rms_a * i_rms_a * dt_s)))
    grid = np.arange(edges[0], edges[-1] + 1e-9, THERMAL_DT_S)
    if grid.size < 2:
        grid = np.array([edges[0], edges[-1]])
    q_g = np.interp(grid, edges, q)
    i2 = np.maximum(np.diff(q_g) / np.diff(grid), 0.0)
    cool = np.interp(grid[:-1], time_s, coolant_c)
    return np.sqrt(i2), np.asarray(cool, dtype=float)


def motor_temp_max_c(model_source: MotorThermalParameters | ThermalNetwork, initial_c: float,
                     i_rms_a: FloatArray, coolant_c: FloatArray) -> float:
    """Hottest node over the run [°C]; inputs on the uniform THERMAL_DT_S grid."""
    model = MotorThermalModel(model_source, THERMAL_DT_S, initial_c)
    step = model.step
    hottest = model.hottest_temp_c
    for i, c in zip(i_rms_a.tolist(), coolant_c.tolist(), strict=True):
        step(i, c)
        t = model.hottest_temp_c
        if t > hottest:
            hottest = t
    return float(hottest)


@dataclass(frozen=True)
class LoadProfile:
    """A load profile on its own (possibly non-uniform) time base."""

    time_s: FloatArray
    dt_s: FloatArray
    power_w: FloatArray
    voltage_guess_v: FloatArray
    cell_temp_c: FloatArray
    motor_rms_a: FloatArray  # (n_motors, N)
    coolant_c: FloatArray  # (n_motors, N)


def evaluate(profile: LoadProfile, pack: PackSetup,
             thermal: MotorThermalParameters | ThermalNetwork,
             motor_initial_c: float) -> Outcome:
    """Both constraints on ``profile``."""
    current = pack_current_from_power(pack, profile.time_s, profile.power_w,
                                      profile.voltage_guess_v, profile.cell_temp_c)
    soc = soc_trace(pack, profile.time_s, current, profile.cell_temp_c)
    temps = []
    for m in range(profile.motor_rms_a.shape[0]):
        i_g, c_g = uniform_heat(profile.time_s, profile.dt_s, profile.motor_rms_a[m],
                                profile.coolant_c[m])
        temps.append(motor_temp_max_c(thermal, motor_initial_c, i_g, c_g))
    return Outcome(soc_min_fraction=float(np.min(soc)), motor_temp_max_c=max(temps),
                   pack_current_peak_a=float(np.max(current)),
                   energy_kwh=float(np.sum(profile.power_w * profile.dt_s)) / 3.6e6)
