"""Driver and scenario: follow the paced speed profile by torque demand, lap by lap.

Scenario (Quilici et al.'s (2026) endurance test): a hold at the start (the controller's estimators
settle), ``check_laps`` system-check laps at a gentle pace, then ``stints`` stints of
``laps_per_stint`` laps separated by a stop for the driver change (brake to standstill, wait
``driver_change_s``).

Per tick the driver looks ``preview_s`` ahead on the profile: v* = pace · v_profile(s + v·t_p),
demands the force m_eq · k (v* − v) + road load + grade, and turns it into a torque request per
motor (capped by the driver's power cap) or, when negative, a regenerative torque (up to
``regen_torque_max_nm``) with the friction brakes taking the rest.
"""

from __future__ import annotations

import random
from enum import IntEnum

from controller.vehicle.params import VehicleParameters
from sim_harness.sim.config import DriverSim, ScenarioSim
from sim_harness.sim.track import Track
from sim_harness.vehicle.dynamics import grade_force_n, road_load_force_n


class Phase(IntEnum):
    """Where in the scenario the car is."""

    HOLD = 0
    DRIVE = 1
    STOP = 2
    FINISHED = 3


# the members as module constants: a module global is read in a fraction of the time an enum
# member is looked up on its class (per tick, in the comparisons below)
HOLD, DRIVE, STOP, FINISHED = Phase.HOLD, Phase.DRIVE, Phase.STOP, Phase.FINISHED


class Driver:
    """State machine + speed follower (see the module docstring)."""

    def __init__(self, cfg: DriverSim, scenario: ScenarioSim, track: Track,
                 vehicle: VehicleParameters, ambient_c: float, n_motors: int,
                 gear_ratio: float, wheel_radius_m: float, gear_efficiency: float,
                 max_brake_decel_mps2: float, laps_limit: int | None = None,
                 seed: int = 0) -> None:
        self.cfg = cfg
        self.sc = scenario
        self.track = track
        self.vehicle = vehicle
        self.ambient_c = ambient_c
        self.n = n_motors
        self._m_eq = vehicle.equivalent_mass_kg
        self._nm_per_n = wheel_radius_m / (gear_ratio * n_motors)  # motor N·m per wheel N
        self._w_per_mps = gear_ratio / wheel_radius_m
        self._eta = gear_efficiency
        self._brake_n = max_brake_decel_mps2 * self._m_eq
        planned = scenario.check_laps + scenario.stints * scenario.laps_per_stint
        self.planned_laps = planned if laps_limit is None else min(planned, laps_limit)
        self.stops_after = {scenario.check_laps + j * scenario.laps_per_stint
                            for j in range(1, scenario.stints)}
        self.phase = Phase.HOLD
        self.phase_t_s = 0.0
        self.laps_done = 0
        self.target_mps = 0.0
        self.force_cmd_n = 0.0
        self.stopped_s = 0.0
        self._rng = random.Random(seed)
        self.lap_pace = cfg.pace
        #: k · m of the plant's cornering drag [kg] (the driver feels it; set by the plant).
        self.k_corner_n = 0.0
        # per-tick lookups on plain lists (the track's arrays, same values)
        self._ds = track.ds_m
        self._n_grid = track.n
        self._speed = track.speed_profile_mps.tolist()
        self._grade = track.grade_sin.tolist()
        self._curv = track.curvature_per_m.tolist()

    def lap_finished(self) -> None:
        """Called when the car crosses the line (a lap completed)."""
        self.laps_done += 1
        self.lap_pace = min(1.0, self.cfg.pace * (1.0 + self._rng.gauss(0.0,
                                                                       self.cfg.pace_lap_sigma)))
        if self.laps_done >= self.planned_laps:
            self.phase = FINISHED
        elif self.laps_done in self.stops_after:
            self.phase, self.phase_t_s = STOP, 0.0

    def resistance_n(self, s_m: float, v_mps: float) -> tuple[float, float, float]:
        """(road load, grade force, cornering drag) [N] at distance ``s_m`` and speed ``v_mps``
        — the resistance the driver compensates (the plant's, with the same arithmetic)."""
        j = int(s_m / self._ds) % self._n_grid
        return (road_load_force_n(self.vehicle, v_mps, self.ambient_c),
                grade_force_n(self.vehicle, self._grade[j]),
                self.k_corner_n * v_mps * v_mps * abs(self._curv[j]))

    def command(self, t_s: float, dt_s: float, s_m: float, v_mps: float,
                resistance_n: tuple[float, float, float]) -> tuple[float, float]:
        """(torque request per motor [N·m], wanted braking force [N] ≥ 0) for this tick.

        ``resistance_n``: :meth:`resistance_n` at (``s_m``, ``v_mps``) (the plant has it).
        """
        cfg = self.cfg
        self.phase_t_s += dt_s
        phase = self.phase
        if phase is HOLD and self.phase_t_s >= self.sc.start_hold_s:
            phase = self.phase = DRIVE
            self.phase_t_s = 0.0
        if phase is not DRIVE:
            self.target_mps = 0.0
            if phase is STOP:
                if v_mps < 0.05:
                    self.stopped_s += dt_s
                    if self.stopped_s >= self.sc.driver_change_s:
                        self.phase, self.phase_t_s, self.stopped_s = DRIVE, 0.0, 0.0
                else:
                    # brake the car to a halt at the profile's braking rate (regen first)
                    f = -min(self._brake_n, self._m_eq * cfg.speed_gain_per_s * v_mps + 1.0)
                    self.force_cmd_n = f
                    return self._split(f, v_mps)
            self.force_cmd_n = -self._brake_n
            return 0.0, self._brake_n if v_mps > 0.0 else 0.0
        pace = cfg.check_lap_pace if self.laps_done < self.sc.check_laps else self.lap_pace
        i = int((s_m + v_mps * cfg.preview_s) / self._ds) % self._n_grid
        v_t = pace * self._speed[i]
        self.target_mps = v_t
        road, grade, corner = resistance_n
        f = self._m_eq * cfg.speed_gain_per_s * (v_t - v_mps) + road + grade + corner
        self.force_cmd_n = f
        return self._split(f, v_mps)

    def _split(self, f_n: float, v_mps: float) -> tuple[float, float]:
        cfg = self.cfg
        if f_n >= 0.0:
            t = f_n * self._nm_per_n / self._eta
            w = v_mps * self._w_per_mps
            if w > 1.0:
                t = min(t, cfg.power_cap_kw * 1000.0 / (self.n * w))
            return t, 0.0
        t = max(f_n * self._nm_per_n * self._eta, -cfg.regen_torque_max_nm)
        return t, -f_n

    def brake_force_n(self, wanted_n: float, regen_torque_nm: float) -> float:
        """Friction-brake force [N] that tops up the delivered regen to the wanted braking."""
        if wanted_n <= 0.0:
            return 0.0
        # regenerating, the gearbox loss adds to the wheel torque: F = −T / (r/(G n) · η)
        regen_n = -regen_torque_nm / (self._nm_per_n * self._eta) if regen_torque_nm < 0.0 \
            else 0.0
        return min(self._brake_n, max(0.0, wanted_n - regen_n))
