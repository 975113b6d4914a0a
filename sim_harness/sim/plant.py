"""The ET-17 plant: vehicle, driver, two motors + inverters, truth pack and BMS, motor thermal
"truth" networks, coolant loop; advanced one control period at a time in simulated time.

Vehicle: Falai et al. (2022), eq. 18 plus grade in the force domain,
(m + m_r) dv/dt = F_traction − (A + B v + C v²) − m g sin α − k m v² |κ| − F_brake, with the
road-load and grade forces from :mod:`sim_harness.vehicle.dynamics` (one implementation of eq. 16)
and a tyre cornering drag (k ≈ slip angle; not in eq. 18, which Falai et al. (2022) fitted on
straight roads). Traction F = Σ T G η / r (regenerating: Σ T G / (η r)).

Motor thermal truth: :class:`controller.thermal.MotorThermalModel` on the controller's motor file
with other calibration multipliers (``[motor_thermal]``); iron loss enters as an equivalent
current I_eq² = I² + P_fe / (3 R_20) (heats the winding nodes: conservative). Coolant: one lumped
loop, C dT/dt = Σ losses (motor copper + iron, inverter) − (UA_0 + UA_v v)(T − T_amb) (every
loss ends in the coolant; the pump keeps both motors at the loop temperature).
"""

from __future__ import annotations

import math

import numpy as np
from cantools.database.can import Database

from controller.battery.params import load_cell_parameters
from controller.config.settings import Settings
from controller.thermal.model import MotorThermalModel, MotorThermalPair
from controller.thermal.params import Calibration, load_motor_thermal_parameters
from controller.vehicle.params import VehicleParameters
from sim_harness.sim.battery import TruthPack
from sim_harness.sim.config import SimSettings
from sim_harness.sim.driver import FINISHED, STOP, Driver
from sim_harness.sim.powertrain import PlantLimits, Powertrain
from sim_harness.sim.sensors import PlantView
from sim_harness.sim.track import Track, build_track


def vehicle_parameters(sim: SimSettings) -> VehicleParameters:
    """The truth vehicle as :class:`VehicleParameters` (grade on, no auxiliaries)."""
    v = sim.vehicle
    return VehicleParameters(
        name="ET-17 (sim truth)", mass_kg=v.mass_kg, rotating_mass_kg=v.rotating_mass_kg,
        road_load_a_n=v.road_load_a_n, road_load_b_n_per_mps=v.road_load_b_n_per_mps,
        road_load_c_n_per_mps2=v.road_load_c_n_per_mps2, drive_efficiency=v.gear_efficiency,
        use_grade=True, reference_temp_c=sim.coolant.ambient_temp_c,
        provenance={"source": sim.source, "section": "vehicle"})


class Plant:
    """Everything that is not the controller (see the module docstring)."""

    def __init__(self, settings: Settings, db: Database, sim: SimSettings, seed: int,
                 laps_limit: int | None = None) -> None:
        self.settings = settings
        self.sim = sim
        rng = np.random.default_rng(seed)
        b = settings.battery
        ambient = sim.coolant.ambient_temp_c
        self.ambient_c = ambient
        cell = load_cell_parameters(settings.resolve(b.cell_params))
        self.pack = TruthPack(cell, sim.battery, b.n_series, b.n_parallel, ambient, rng)
        self.track: Track = build_track(sim.track)
        self.vehicle = vehicle_parameters(sim)
        v = sim.vehicle
        n = len(settings.motor.units)
        self.n = n
        mparams = load_motor_thermal_parameters(settings.resolve(settings.motor.thermal_params))
        mt = sim.motor_thermal
        truth = mparams.with_calibration(Calibration(
            convection_scale=mparams.calibration.convection_scale * mt.convection_scale,
            contact_scale=mparams.calibration.contact_scale * mt.contact_scale,
            capacitance_scale=mparams.calibration.capacitance_scale * mt.capacitance_scale))
        period = settings.loop.period_s
        self.motors = [MotorThermalModel(truth, period, mt.initial_temp_c) for _ in range(n)]
        self._pair = MotorThermalPair(self.motors[0], self.motors[1]) if n == 2 else None
        self.t_max_c = truth.t_max_c
        self.powertrain = Powertrain(sim.powertrain, n, mparams.current.factor, v.gear_ratio,
                                     v.wheel_radius_m)
        self._r20 = 3.0 * sim.powertrain.phase_resistance_ohm
        self.driver = Driver(sim.driver, sim.scenario, self.track, self.vehicle, ambient, n,
                             v.gear_ratio, v.wheel_radius_m, v.gear_efficiency,
                             v.max_brake_decel_mps2, laps_limit, seed + 2)
        self._m_eq = self.vehicle.equivalent_mass_kg
        self._n_per_nm = v.gear_ratio / v.wheel_radius_m
        self._eta = v.gear_efficiency
        self.driver.k_corner_n = v.cornering_drag_coeff * v.mass_kg
        self.coolant_c = sim.coolant.initial_temp_c
        self.speed_mps = 0.0
        self.distance_m = 0.0
        self.t_s = 0.0
        self.brake_force_n = 0.0
        self.torque_request_nm = 0.0
        self.energy_out_j = 0.0
        self.energy_in_j = 0.0
        self.bms_dcl_a = 0.0
        self.bms_ccl_a = 0.0
        self.view = PlantView(n)
        #: Hottest winding section of each truth motor [°C] (kept by advance()).
        self.winding_temp_c = [m.winding_temp_c for m in self.motors]
        # per-tick constants
        self._inv_eta = 1.0 / self._eta
        self._lap_len_m = self.track.length_m
        c = sim.coolant
        self._ua_w_per_k = c.radiator_ua_w_per_k
        self._ua_per_mps_w_per_k = c.radiator_ua_per_mps_w_per_k
        self._coolant_capacity_j_per_k = c.heat_capacity_j_per_k
        self._soc_offset_pct = sim.bms.soc_offset_pct
        self._inv_rise_k = sim.powertrain.inverter_temp_rise_k
        self._i_max_a = settings.motor.max_current_a
        self.lap_crossings_s: list[float] = []
        self.stopped_total_s = 0.0
        self.refresh_bms()

    # ------------------------------------------------------------------ BMS
    def refresh_bms(self) -> None:
        """Group voltages/temperatures and the truth BMS's DCL/CCL (at the BMS report rate)."""
        p = self.pack
        p.refresh_groups(self.powertrain.pack_current_a)
        c = self.sim.bms
        fv = (p.cell_v_min - c.dcl_zero_cell_v) / (c.dcl_full_cell_v - c.dcl_zero_cell_v)
        ft = (c.temp_derate_zero_c - p.cell_t_max) / (c.temp_derate_zero_c
                                                      - c.temp_derate_start_c)
        self.bms_dcl_a = c.dcl_max_a * max(0.0, min(1.0, fv, ft))
        v_max = p.params.voltage_max_v
        fc = (v_max - p.cell_v_max) / 0.1
        self.bms_ccl_a = c.ccl_max_a * max(0.0, min(1.0, fc, ft))
        self._update_view()

    def _update_view(self) -> None:
        v, p, pt = self.view, self.pack, self.powertrain
        v.pack_current_a = pt.pack_current_a
        v.pack_voltage_v = p.voltage_v
        v.bms_soc_pct = 100.0 * p.soc + self._soc_offset_pct
        v.bms_dcl_a, v.bms_ccl_a = self.bms_dcl_a, self.bms_ccl_a
        v.cell_temp_max_c, v.cell_temp_min_c = p.cell_t_max, p.cell_t_min
        v.cell_v_min, v.cell_v_max = p.cell_v_min, p.cell_v_max
        v.cell_v_mean = p.voltage_v / p.ns
        v.motor_rpm = pt.speed_rpm
        rise = self._inv_rise_k
        i_max = self._i_max_a
        coolant = self.coolant_c
        i_rms, torque, i_dc = pt.i_rms_a, pt.torque_nm, pt.i_dc_a
        peak_to_rms = pt.peak_to_rms
        for k in range(self.n):
            v.phase_peak_a[k] = math.copysign(i_rms[k], torque[k]) / peak_to_rms
            v.inverter_dc_a[k] = i_dc[k]
            v.inverter_temp_c[k] = coolant + rise * i_rms[k] / i_max
            v.motor_sensor_temp_c[k] = self.motors[k].sensor_temp_c
        v.coolant_temp_c = coolant
        v.ambient_temp_c = self.ambient_c
        v.speed_mps = self.speed_mps

    # ------------------------------------------------------------------ step
    def advance(self, dt_s: float, lim: PlantLimits, charge_reason: int) -> None:
        """One period with the limits the controller published at its start."""
        d, pt, pack = self.driver, self.powertrain, self.pack
        v0 = self.speed_mps
        s0 = self.distance_m
        # road load, grade and cornering drag at (s0, v0): the driver compensates them and the
        # vehicle feels them (computed once for both; the driver's k_corner_n is the plant's)
        resistance = d.resistance_n(s0, v0)
        t_req, brake_wanted = d.command(self.t_s, dt_s, s0, v0, resistance)
        self.torque_request_nm = t_req
        pt.drive(t_req, v0, pack, lim, self.winding_temp_c, charge_reason)
        i_pack = pt.pack_current_a
        pack.step(i_pack, dt_s)
        e = pack.voltage_v * i_pack * dt_s
        if e > 0.0:
            self.energy_out_j += e
        else:
            self.energy_in_j -= e
        # vehicle (force domain)
        f_trac = 0.0
        t_mean = 0.0
        n = self.n
        n_per_nm, eta, inv_eta = self._n_per_nm, self._eta, self._inv_eta
        for tk in pt.torque_nm:
            f_trac += tk * n_per_nm * (eta if tk > 0.0 else inv_eta)
            t_mean += tk / n
        brake = d.brake_force_n(brake_wanted, t_mean)
        self.brake_force_n = brake
        road, grade, corner = resistance
        f_res = road + grade + corner
        v1 = v0 + dt_s * (f_trac - f_res - brake) / self._m_eq
        if v1 < 0.0 or (v0 == 0.0 and f_trac <= f_res and f_trac < 0.5):
            v1 = 0.0  # brakes/rolling resistance hold the car; it never rolls back
        self.speed_mps = v1
        s1 = self.distance_m = s0 + 0.5 * (v0 + v1) * dt_s
        self.t_s += dt_s
        if d.phase is STOP:
            self.stopped_total_s += dt_s
        lap_len = self._lap_len_m
        if int(s1 / lap_len) > int(s0 / lap_len):
            frac = (math.floor(s1 / lap_len) * lap_len - s0) / max(s1 - s0, 1e-12)
            self.lap_crossings_s.append(self.t_s - dt_s + frac * dt_s)
            d.lap_finished()
        # motor thermal truth + coolant
        p_fe = pt.iron_loss_w
        r20 = self._r20
        i_rms, loss = pt.i_rms_a, pt.loss_w
        coolant = self.coolant_c
        q = 0.0
        for k in range(n):
            q += loss[k]
        if self._pair is not None:
            self._pair.step(math.sqrt(i_rms[0] ** 2 + p_fe / r20), coolant,
                            math.sqrt(i_rms[1] ** 2 + p_fe / r20), coolant)
        else:
            for k, m in enumerate(self.motors):
                m.step(math.sqrt(i_rms[k] ** 2 + p_fe / r20), coolant)
        winding = self.winding_temp_c
        for k, m in enumerate(self.motors):
            winding[k] = m.winding_temp_c
        ua = self._ua_w_per_k + self._ua_per_mps_w_per_k * v1
        self.coolant_c = coolant + dt_s * (q - ua * (coolant - self.ambient_c)) / \
            self._coolant_capacity_j_per_k
        self._update_view()

    @property
    def finished(self) -> bool:
        """The scenario is over (last lap completed)."""
        return self.driver.phase is FINISHED
