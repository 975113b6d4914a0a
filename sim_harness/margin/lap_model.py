"""The recorded lap speed trace driven with scaled battery power through the longitudinal model
(``sim_harness.vehicle.dynamics``, Falai et al. (2022), eq. 18) — the "full vehicle model" side of
the study.

Per recorded sample k (position s_k, distance step ds_k = v_k dt_k):

- **traction** samples (wheel power > 0, v > ``V_MIN_MPS``): the kinetic energy advances by
  ds·(k_P·P_wheel/v' − F_road(v') − F_res,k), where F_res,k = P_wheel/v − (m + m_r) a − F_road(v)
  is what the model lacks at that position in the record (cornering drag, grade, efficiency map;
  (m + m_r) a taken as the step's kinetic-energy change over ds, so the ×1 trace is exact):
  at k_P = 1 the trace reproduces the record, and a scaled car meets the same unmodelled forces;
- **braking/coasting** samples (Falai et al.'s (2022) braking treatment: braking taken from the
  record): the car reaches the recorded speed there — corner speeds are grip-limited, not
  power-limited — and brakes earlier for it: a backward pass from every recorded braking sample
  with the record's hardest braking deceleration caps the speed before it; where that cap binds on
  a traction sample the car brakes instead of driving (no traction power, no motor current).

The scaled car then holds each distance step for dt' = ds / v̄'; battery power is k_P·P on
traction samples (the recorded power elsewhere: regeneration as recorded), the motor RMS current
scales with the traction force, I' = I·k_P·v/v' (torque ∝ force at fixed gearing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.vehicle.params import VehicleParameters
from sim_harness.margin.constraints import LoadProfile
from sim_harness.margin.record import BoolArray, EnduranceRecord, FloatArray
from sim_harness.vehicle.dynamics import road_load_force_n, wheel_power_w

V_MIN_MPS = 1.0
BRAKE_PERCENTILE = 100.0
MIN_BRAKE_DECEL_MPS2 = 1.0


@dataclass(frozen=True)
class ScaledTrace:
    """The scaled run: its load profile and the race figures."""

    profile: LoadProfile
    speed_mps: FloatArray
    in_race: BoolArray
    race_time_s: float
    race_distance_m: float


def _accel(rec: EnduranceRecord) -> FloatArray:
    """Forward-difference acceleration [m/s²] (last sample repeats)."""
    a = np.diff(rec.speed_mps) / np.diff(rec.time_s)
    return np.asarray(np.concatenate((a, a[-1:])), dtype=float)


def scaled_trace(rec: EnduranceRecord, params: VehicleParameters, power_scale: float,
                 ambient_c: float = 20.0) -> ScaledTrace:
    """Drive the record's lap with battery power × ``power_scale`` (see the module docstring)."""
    v = rec.speed_mps
    dt = rec.dt_s
    a = _accel(rec)
    m_eq = params.equivalent_mass_kg
    p_batt = rec.pack_power_w
    p_wheel = np.asarray(wheel_power_w(params, p_batt, 0.0), dtype=float)
    traction = (p_wheel > 0.0) & (v > V_MIN_MPS)
    v_safe = np.maximum(v, V_MIN_MPS)
    ds = v * dt
    v_following = np.concatenate((v[1:], v[-1:]))
    ke_per_m = 0.5 * m_eq * (v_following**2 - v**2) / np.maximum(ds, 1e-9)
    f_res = np.where(traction, p_wheel / v_safe - ke_per_m
                     - road_load_force_n(params, v, ambient_c), 0.0)
    braking = (~traction) & (v > V_MIN_MPS)
    dec = -a[braking & (a < 0.0)]
    a_brake = max(MIN_BRAKE_DECEL_MPS2,
                  float(np.percentile(dec, BRAKE_PERCENTILE)) if dec.size else 0.0)
    n = rec.n
    # the recorded speed binds on braking samples and at each braking zone's exit
    after = np.concatenate(([False], braking[:-1]))
    cap = np.where(braking | after | (v <= V_MIN_MPS), v, np.inf)
    back = cap.copy()
    for k in range(n - 2, -1, -1):
        lim = math.sqrt(back[k + 1] ** 2 + 2.0 * a_brake * ds[k]) if math.isfinite(
            back[k + 1]) else math.inf
        if lim < back[k]:
            back[k] = lim
    vs = [0.0] * n
    early = [False] * n
    vl, bl, pw, fr, dsl, trl = (v.tolist(), back.tolist(), p_wheel.tolist(), f_res.tolist(),
                                ds.tolist(), traction.tolist())
    a_n = params.road_load_a_n
    b_n = params.road_load_b_n_per_mps
    c_n = params.road_load_c_n_per_mps2
    vc = vl[0]
    for k in range(n):
        vs[k] = vc
        if k == n - 1:
            break
        if vl[k] <= V_MIN_MPS:
            vc = vl[k + 1]
            continue
        ve = max(vc, 0.5)
        road = a_n + b_n * ve + c_n * ve * ve
        if trl[k]:
            e = 0.5 * m_eq * vc * vc + dsl[k] * (power_scale * pw[k] / ve - road - fr[k])
            v_next = math.sqrt(2.0 * e / m_eq) if e > 0.0 else 0.0
            if v_next > bl[k + 1]:
                early[k] = True
                v_next = bl[k + 1]
        else:
            e = 0.5 * m_eq * vc * vc - dsl[k] * road
            coast = math.sqrt(2.0 * e / m_eq) if e > 0.0 else 0.0
            v_next = min(max(coast, vl[k + 1]), bl[k + 1])
        vc = v_next
    v_new = np.asarray(vs)
    v_next_arr = np.concatenate((v_new[1:], v_new[-1:]))
    v_mean = 0.5 * (v_new + v_next_arr)
    moving = v > V_MIN_MPS
    dt_new = np.where(moving & (v_mean > 0.1), ds / np.maximum(v_mean, 0.1), dt)
    early_a = np.asarray(early)
    drive = traction & ~early_a
    power = np.where(drive, power_scale * p_batt, np.where(early_a, 0.0, p_batt))
    ratio = np.where(drive, power_scale * v / np.maximum(v_new, V_MIN_MPS), 1.0)
    ratio = np.where(early_a, 0.0, ratio)
    rms = rec.motor_rms_a * ratio[None, :]
    t_new = rec.time_s[0] + np.concatenate(([0.0], np.cumsum(dt_new[:-1])))
    volt = rec.pack_voltage_v
    profile = LoadProfile(time_s=t_new, dt_s=dt_new, power_w=power, voltage_guess_v=volt,
                          cell_temp_c=rec.cell_temp_c, motor_rms_a=rms, coolant_c=rec.coolant_c)
    race = rec.in_race
    return ScaledTrace(profile=profile, speed_mps=v_new, in_race=race,
                       race_time_s=float(np.sum(dt_new[race])),
                       race_distance_m=float(np.sum(ds[race])))


def first_order_profile(rec: EnduranceRecord, power_scale: float) -> LoadProfile:
    """Quilici et al.'s (2026) scaling: the recorded time base with battery power and motor RMS
    current × ``power_scale``."""
    return LoadProfile(time_s=rec.time_s, dt_s=rec.dt_s, power_w=power_scale * rec.pack_power_w,
                       voltage_guess_v=rec.pack_voltage_v, cell_temp_c=rec.cell_temp_c,
                       motor_rms_a=power_scale * rec.motor_rms_a, coolant_c=rec.coolant_c)
