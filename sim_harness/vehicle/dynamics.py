"""Longitudinal dynamics of Falai et al. (2022), eq. 18 with grade, solved in the kinetic-energy
domain.

    (m + m_r) v dv/dt = P_wheel − v (A + B v + C v²) − m g sin(α) v − v F_brake

P_wheel comes from the battery power: net = P_batt − P_aux − P_base (auxiliaries only when the
parameters say so); η_b2r · net when driving; when ``regen_efficiency`` is set, net / η_regen when
regenerating (the wheel gives more than the battery receives), otherwise η_b2r · net as eq. 18 does.

The force and power functions below use only arithmetic and ``abs``, so they take plain floats (the
10 ms loop) or numpy arrays (fitting) alike: one implementation of each equation.
"""

from __future__ import annotations

import math
from typing import Any, TypeAlias

from controller.vehicle.params import GRAVITY_MPS2, KELVIN_OFFSET, VehicleParameters

#: float or numpy array: every function below is pure arithmetic on it (hence ``Any``).
Num: TypeAlias = Any

#: Deceleration the friction brakes supply to hold or stop the car at measured standstill [m/s²].
HOLD_DECEL_MPS2 = 3.0


def road_load_force_n(
    params: VehicleParameters, speed_mps: Num, ambient_temp_c: Num | float
) -> Num:
    """A + B v + C v² [N] at the ambient temperature (eq. 16, temperature terms when enabled).

    Rolling: A·(1 + k_f (T_ref − T)); aerodynamic: C·(T_ref + 273.15)/(T + 273.15) (air density
    p/(R T) at constant pressure) when ``air_density_temperature`` is set.
    """
    dtemp = params.reference_temp_c - ambient_temp_c
    a_n = params.road_load_a_n * (1.0 + params.rolling_temp_coeff_per_k * dtemp)
    c_n = params.road_load_c_n_per_mps2
    if params.air_density_temperature:
        c_n = c_n * (params.reference_temp_c + KELVIN_OFFSET) / (
            ambient_temp_c + KELVIN_OFFSET
        )
    v = speed_mps
    return a_n + params.road_load_b_n_per_mps * v + c_n * v * v


def grade_force_n(params: VehicleParameters, grade_sin: Num) -> Num:
    """m g sin(α) [N] (positive uphill); zero when the model ignores grade."""
    if not params.use_grade:
        return 0.0 * grade_sin
    return params.mass_kg * GRAVITY_MPS2 * grade_sin


def wheel_power_w(params: VehicleParameters, battery_power_w: Num, aux_power_w: Num | float) -> Num:
    """Mechanical power at the wheels [W] from battery power (discharge positive) [W]."""
    net = battery_power_w - params.aux_base_power_w
    if params.use_aux:
        net = net - aux_power_w
    if params.regen_efficiency is None:
        return params.drive_efficiency * net
    drive = 0.5 * (net + abs(net))
    regen = net - drive
    return params.drive_efficiency * drive + regen / params.regen_efficiency


def battery_power_for_wheel_w(
    params: VehicleParameters, wheel_power: float, aux_power_w: float = 0.0
) -> float:
    """Inverse of :func:`wheel_power_w`: battery power [W] giving ``wheel_power`` [W]."""
    if wheel_power >= 0.0 or params.regen_efficiency is None:
        net = wheel_power / params.drive_efficiency
    else:
        net = wheel_power * params.regen_efficiency
    net += params.aux_base_power_w
    if params.use_aux:
        net += aux_power_w
    return net


class LongitudinalModel:
    """Fixed-step solver of eq. 18 in the kinetic-energy domain (no singularity at v = 0).

    ``step`` advances one step with explicit Euler on E = ½ (m + m_r) v²; the state never goes
    negative (the car does not roll back). Plain floats only.
    """

    __slots__ = ("_hold_a", "_mass_eq", "_params", "speed_mps")

    def __init__(self, params: VehicleParameters, speed_mps: float = 0.0) -> None:
        self._params = params
        self._mass_eq = params.equivalent_mass_kg
        self._hold_a = HOLD_DECEL_MPS2
        self.speed_mps = max(0.0, float(speed_mps))

    def step(
        self,
        dt_s: float,
        battery_power_w: float,
        aux_power_w: float = 0.0,
        grade_sin: float = 0.0,
        ambient_temp_c: float = 20.0,
        brake_force_n: float = 0.0,
        hold: bool = False,
        regen_ref_speed_mps: float = 0.0,
    ) -> float:
        """Advance ``dt_s`` [s] and return the new speed [m/s].

        ``brake_force_n`` [N ≥ 0] is the friction-brake force; ``hold`` means the brakes hold or
        stop the car (measured standstill): it is held once slower than ``HOLD_DECEL · dt``,
        otherwise braked at ``HOLD_DECEL_MPS2``. With ``regen_ref_speed_mps`` > 0, negative wheel
        power (regeneration) acts as the force P_wheel / v_ref (a motor torque), not as a power:
        a power held while the car slows would give an ever larger braking force.
        """
        p = self._params
        v = self.speed_mps
        m_eq = self._mass_eq
        if hold:
            if v <= self._hold_a * dt_s:
                self.speed_mps = 0.0
                return 0.0
            brake_force_n = max(brake_force_n, m_eq * self._hold_a)
        force_n = road_load_force_n(p, v, ambient_temp_c) + grade_force_n(p, grade_sin)
        wheel_w = wheel_power_w(p, battery_power_w, aux_power_w)
        if wheel_w < 0.0 and regen_ref_speed_mps > 0.0:
            wheel_w *= v / regen_ref_speed_mps
        power_w = wheel_w - v * (force_n + brake_force_n)
        energy_j = 0.5 * m_eq * v * v + dt_s * power_w
        v_new = math.sqrt(2.0 * energy_j / m_eq) if energy_j > 0.0 else 0.0
        self.speed_mps = v_new
        return v_new
