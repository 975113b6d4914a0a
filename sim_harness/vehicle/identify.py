"""Identification of the vehicle model as Falai et al. (2022), §2.4.2, on real driving records.

1. Coastdown phases (wheel power ≈ 0: |P_batt − P_aux − P_base| below ``COAST_POWER_W``, moving,
   decelerating less than ``COAST_MAX_DECEL_MPS2``, ≥ ``COAST_MIN_S`` long) are cut out and
   regrouped; A and C (B = 0, eq. 17) — and, in
   the full model, the rolling-resistance temperature coefficient — minimise eq. 20,
   v [(m + m_r) dv/dt + A + C v² + m g sin α].
2. With A, C fixed, m_r and η_b2r (full model: also η_regen and the base load P_base) minimise
   eq. 21, (m + m_r) v dv/dt − P_wheel(P_batt) + v (A + C v² + m g sin α), over driving samples
   without suspected friction braking.
3. Repeat 1–2 with the new m_r until it changes by less than ``MR_TOL_KG``.
All fits: ``scipy.optimize.least_squares(method="trf")``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from controller.errors import DataError
from controller.vehicle.params import VehicleParameters
from sim_harness.vehicle.dynamics import grade_force_n, road_load_force_n, wheel_power_w
from sim_harness.vehicle.signals import ACCEL_WINDOW_S, TripSignals

COAST_POWER_W = 400.0
COAST_MIN_S = 2.0
COAST_MIN_MPS = 4.0
#: harder deceleration than road load can give (≈ 0.6 m/s² for a car at 150 km/h): friction brakes
COAST_MAX_DECEL_MPS2 = 1.0
DRIVE_MIN_MPS = 1.0
#: deceleration beyond which regeneration samples may include friction braking [m/s²]
REGEN_MAX_DECEL_MPS2 = 1.0
MR_TOL_KG = 0.5
MAX_ITER = 20


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


def idle_power_w(sig: TripSignals) -> float:
    """Median battery power net of the logged auxiliaries at standstill [W] (0 if never still)."""
    still = (sig.speed_mps < 0.1) & (sig.valid > 0.5)
    if still.sum() < 10:
        return 0.0
    return float(np.median((sig.battery_power_w - sig.aux_power_w)[still]))


def coast_mask(sig: TripSignals) -> np.ndarray:
    """Samples inside coastdown phases: battery power at its idle level (the logged auxiliaries plus
    the trip's standstill base load) within ``COAST_POWER_W``, moving, decelerating, for at least
    ``COAST_MIN_S``. Data processing only: the same phases for every model variant."""
    net = sig.battery_power_w - sig.aux_power_w - idle_power_w(sig)
    cand = ((np.abs(net) < COAST_POWER_W) & (sig.speed_mps > COAST_MIN_MPS)
            & (sig.accel_mps2 < 0.0) & (sig.accel_mps2 > -COAST_MAX_DECEL_MPS2)
            & (sig.valid > 0.5))
    dt = float(np.median(sig.dt_s))
    # trim the transitions: the differentiating filter's half-window at each end
    trim = int(np.ceil(0.5 * ACCEL_WINDOW_S / dt)) + 1
    out = np.zeros(cand.size, dtype=bool)
    for s, e in _runs(cand):
        if (e - s) * dt >= COAST_MIN_S and e - s > 2 * trim:
            out[s + trim:e - trim] = True
    return out


def _stack(sigs: list[TripSignals], masks: list[np.ndarray]) -> dict[str, np.ndarray]:
    keys = ("speed_mps", "accel_mps2", "grade_sin", "ambient_temp_c", "aux_power_w",
            "battery_power_w")
    return {k: np.concatenate([getattr(s, k)[m] for s, m in zip(sigs, masks, strict=True)])
            for k in keys}


def fit_road_load(params: VehicleParameters, sigs: list[TripSignals],
                  fit_temperature: bool) -> tuple[VehicleParameters, dict[str, Any]]:
    """Eq. 20 on the coastdown phases: A, C (and k_f when ``fit_temperature``)."""
    from scipy.optimize import least_squares

    masks = [coast_mask(s) for s in sigs]
    d = _stack(sigs, masks)
    n = d["speed_mps"].size
    if n < 50:
        raise DataError(f"vehicle fit: only {n} coastdown samples found, expected at least 50")
    v = d["speed_mps"]

    def unpack(x: np.ndarray) -> VehicleParameters:
        return replace(params, road_load_a_n=float(x[0]), road_load_c_n_per_mps2=float(x[1]),
                       road_load_b_n_per_mps=0.0,
                       rolling_temp_coeff_per_k=float(x[2]) if fit_temperature
                       else params.rolling_temp_coeff_per_k)

    def residual(x: np.ndarray) -> np.ndarray:
        p = unpack(x)
        force = (p.equivalent_mass_kg * d["accel_mps2"]
                 + road_load_force_n(p, v, d["ambient_temp_c"]) + grade_force_n(p, d["grade_sin"]))
        return np.asarray(v * force, dtype=float)

    x0 = [max(params.road_load_a_n, 50.0), max(params.road_load_c_n_per_mps2, 0.2)]
    lo, hi = [0.0, 0.0], [np.inf, np.inf]
    if fit_temperature:
        x0.append(0.0)
        lo.append(-0.1)
        hi.append(0.1)
    sol = least_squares(residual, x0, bounds=(lo, hi), method="trf")
    fitted = unpack(sol.x)
    info = {"coast_samples": int(n), "coast_rms_residual_w": float(np.sqrt(np.mean(sol.fun**2)))}
    return fitted, info


def drive_mask(params: VehicleParameters, sig: TripSignals) -> np.ndarray:
    """Eq. 21 samples: moving, valid, and not suspected of friction braking."""
    p_w = wheel_power_w(params, sig.battery_power_w, sig.aux_power_w)
    ok = (sig.speed_mps > DRIVE_MIN_MPS) & (sig.valid > 0.5)
    if params.regen_efficiency is None:
        return np.asarray(ok & (p_w > 0.0))
    return np.asarray(ok & ((p_w > 0.0) | (sig.accel_mps2 > -REGEN_MAX_DECEL_MPS2)))


def fit_drive(params: VehicleParameters, sigs: list[TripSignals],
              fit_base: bool) -> tuple[VehicleParameters, dict[str, Any]]:
    """Eq. 21: m_r and η_b2r (and η_regen when set, and P_base when ``fit_base``)."""
    from scipy.optimize import least_squares

    masks = [drive_mask(params, s) for s in sigs]
    d = _stack(sigs, masks)
    v = d["speed_mps"]
    if v.size < 100:
        raise DataError(f"vehicle fit: only {v.size} driving samples, expected at least 100")
    regen = params.regen_efficiency is not None

    def unpack(x: np.ndarray) -> VehicleParameters:
        k = 2
        kw: dict[str, Any] = {"rotating_mass_kg": float(x[0]), "drive_efficiency": float(x[1])}
        if regen:
            kw["regen_efficiency"] = float(x[k])
            k += 1
        if fit_base:
            kw["aux_base_power_w"] = float(x[k])
        return replace(params, **kw)

    def residual(x: np.ndarray) -> np.ndarray:
        p = unpack(x)
        res = (p.equivalent_mass_kg * v * d["accel_mps2"]
               - wheel_power_w(p, d["battery_power_w"], d["aux_power_w"])
               + v * (road_load_force_n(p, v, d["ambient_temp_c"])
                      + grade_force_n(p, d["grade_sin"])))
        return np.asarray(res, dtype=float)

    x0 = [params.rotating_mass_kg, params.drive_efficiency]
    lo, hi = [0.0, 0.3], [0.5 * params.mass_kg, 1.2]
    if regen:
        x0.append(params.regen_efficiency or 0.8)
        lo.append(0.3)
        hi.append(1.2)
    if fit_base:
        x0.append(params.aux_base_power_w)
        lo.append(0.0)
        hi.append(3000.0)
    sol = least_squares(residual, x0, bounds=(lo, hi), method="trf", loss="linear")
    info = {"drive_samples": int(v.size),
            "drive_rms_residual_w": float(np.sqrt(np.mean(sol.fun**2)))}
    return unpack(sol.x), info


def identify(sigs: list[TripSignals], start: VehicleParameters, fit_temperature: bool,
             fit_base: bool) -> tuple[VehicleParameters, dict[str, Any]]:
    """The iterated procedure of Falai et al. (2022), §2.4.2 from ``start`` (which sets the model
    switches)."""
    params = replace(start, rotating_mass_kg=0.0)
    history: list[dict[str, float]] = []
    info: dict[str, Any] = {}
    for _ in range(MAX_ITER):
        params, info_rl = fit_road_load(params, sigs, fit_temperature)
        previous = params.rotating_mass_kg
        params, info_dr = fit_drive(params, sigs, fit_base)
        info = {**info_rl, **info_dr}
        history.append({"rotating_mass_kg": params.rotating_mass_kg,
                        "road_load_a_n": params.road_load_a_n,
                        "road_load_c_n_per_mps2": params.road_load_c_n_per_mps2,
                        "drive_efficiency": params.drive_efficiency})
        if abs(params.rotating_mass_kg - previous) < MR_TOL_KG:
            break
    info["iterations"] = history
    return params, info


WINDOW_S = 10.0
#: a window with any deceleration beyond this may contain friction braking: left out [m/s²]
WINDOW_MAX_DECEL_MPS2 = 1.2

#: parameters the windowed refinement may free, with bounds
REFINE_BOUNDS: dict[str, tuple[float, float]] = {
    "road_load_a_n": (0.0, 1000.0),
    "road_load_c_n_per_mps2": (0.0, 3.0),
    "rolling_temp_coeff_per_k": (-0.05, 0.05),
    "rotating_mass_kg": (0.0, 300.0),
    "drive_efficiency": (0.3, 1.2),
    "regen_efficiency": (0.3, 1.0),
    "aux_base_power_w": (0.0, 5000.0),
}


def energy_windows(sig: TripSignals) -> list[tuple[int, int]]:
    """[start, end) windows of ``WINDOW_S`` contiguous valid samples without hard braking."""
    dt = float(np.median(sig.dt_s))
    n = max(2, round(WINDOW_S / dt))
    ok = (sig.valid > 0.5) & (sig.accel_mps2 > -WINDOW_MAX_DECEL_MPS2)
    out = []
    for s, e in _runs(ok):
        for k in range(s, e - n + 1, n):
            out.append((k, k + n))
    return out


def refine_energy(params: VehicleParameters, sigs: list[TripSignals],
                  free: list[str]) -> tuple[VehicleParameters, dict[str, Any]]:
    """Eq. 21 integrated over windows: Σ (P_wheel − v F) T_s − Δ(½ (m + m_r) v²) = 0 per window,
    all ``free`` parameters at once. Integration removes the noise of differentiated speed."""
    from scipy.optimize import least_squares

    parts = []
    for sig in sigs:
        win = energy_windows(sig)
        if not win:
            continue
        starts = np.array([w[0] for w in win])
        ends = np.array([w[1] for w in win])
        parts.append((sig, starts, ends))
    if sum(p[1].size for p in parts) < 20:
        raise DataError("vehicle fit: fewer than 20 energy windows, expected longer records")

    def unpack(x: np.ndarray) -> VehicleParameters:
        values: dict[str, Any] = {k: float(v) for k, v in zip(free, x, strict=True)}
        return replace(params, **values)

    def residual(x: np.ndarray) -> np.ndarray:
        p = unpack(x)
        out = []
        for sig, starts, ends in parts:
            v = sig.speed_mps
            pw = (wheel_power_w(p, sig.battery_power_w, sig.aux_power_w)
                  - v * (road_load_force_n(p, v, sig.ambient_temp_c)
                         + grade_force_n(p, sig.grade_sin)))
            # at standstill (v = 0, no road load) the residual is the wheel power itself: battery
            # power above the auxiliaries and the base load would move the car
            cum = np.concatenate(([0.0], np.cumsum(pw * sig.dt_s)))
            work = cum[ends] - cum[starts]
            ke = 0.5 * p.equivalent_mass_kg * (v[ends - 1] ** 2 - v[starts] ** 2)
            out.append((work - ke) / WINDOW_S)
        return np.concatenate(out)

    x0 = [getattr(params, k) if getattr(params, k) is not None else 0.8 for k in free]
    lo = [REFINE_BOUNDS[k][0] for k in free]
    hi = [REFINE_BOUNDS[k][1] for k in free]
    x0 = [min(max(v, a + 1e-9), b - 1e-9) for v, a, b in zip(x0, lo, hi, strict=True)]
    sol = least_squares(residual, x0, bounds=(lo, hi), method="trf", x_scale="jac")
    info = {"windows": int(sol.fun.size),
            "window_rms_residual_w": float(np.sqrt(np.mean(sol.fun**2)))}
    return unpack(sol.x), info

