"""Vehicle longitudinal-model diagnosis: Falai et al. (2022)'s model and the candidate effects.

Baseline: Falai et al. (2022)'s flat-road, no-auxiliaries, one-efficiency model,
(m + m_r) v dv/dt = η V I − v (A + C v²), identified on CAL as Falai et al. (2022) §2.4.2
(``sim_harness.vehicle.identify.identify``), then A, C, m_r, η refined together on the energy
balance over 10 s windows; its braking treatment (``sim_harness.vehicle.simulate``). Every
structure is a :class:`controller.vehicle.params.VehicleParameters` (the controller's model):

=====================  ===========================================  ===========================
effect                 model change                                 new parameter
=====================  ===========================================  ===========================
road_grade             m g sin α from the elevation (``use_grade``)  none (A, C, m_r, η refitted)
auxiliary_load         P_wheel from P_batt − P_aux − P_base          P_base [W] (``use_aux``)
regen_efficiency       its own efficiency when regenerating          η_regen
speed_dependent_loss   the B·v road-load term                       B [N s/m]
=====================  ===========================================  ===========================

Fits: the energy balance integrated over 10 s windows without hard braking (as
``sim_harness.vehicle.identify.refine_energy``), ``least_squares(method="trf")``. Score: speed
RMSE of the simulated speed (from battery power) on the VAL trips' valid samples [m/s]. The
residual is characterised on the VAL windows' power balance (W), where the effects are
instantaneous: grade power m g sin α v, auxiliary power, regeneration power, v², ….
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from controller.errors import DataError
from controller.vehicle.params import GRAVITY_MPS2, VehicleParameters
from sim_harness.diagnose.core import FloatArray, effective_samples, profile_interval
from sim_harness.vehicle.dynamics import grade_force_n, road_load_force_n, wheel_power_w
from sim_harness.vehicle.identify import WINDOW_S, energy_windows, identify
from sim_harness.vehicle.metrics import distance_km, pct_error
from sim_harness.vehicle.pipeline import start_parameters
from sim_harness.vehicle.records import load_checked_trip
from sim_harness.vehicle.signals import TripSignals
from sim_harness.vehicle.simulate import simulate
from sim_harness.vehicle.trip import Trip

CANDIDATES = ("road_grade", "auxiliary_load", "regen_efficiency", "speed_dependent_loss")
BASE_FREE = ("road_load_a_n", "road_load_c_n_per_mps2", "rotating_mass_kg", "drive_efficiency")
EFFECT_FREE: dict[str, tuple[str, ...]] = {
    "road_grade": (),
    "auxiliary_load": ("aux_base_power_w",),
    "regen_efficiency": ("regen_efficiency",),
    "speed_dependent_loss": ("road_load_b_n_per_mps",),
}
BOUNDS: dict[str, tuple[float, float]] = {
    "road_load_a_n": (0.0, 2000.0),
    "road_load_b_n_per_mps": (0.0, 200.0),
    "road_load_c_n_per_mps2": (0.0, 5.0),
    "rotating_mass_kg": (0.0, 500.0),
    "drive_efficiency": (0.3, 1.2),
    "regen_efficiency": (0.2, 1.2),
    "aux_base_power_w": (0.0, 10000.0),
}
EFFECT_REGRESSOR = {
    "road_grade": "grade power m g sin α · v",
    "auxiliary_load": "auxiliary power P_aux",
    "regen_efficiency": "regeneration power min(P_batt, 0)",
    "speed_dependent_loss": "v²",
}


@dataclass
class VehicleRecord:
    """One checked trip with its derived signals."""

    trip: Trip
    sig: TripSignals


def load_vehicle_records(paths: list[str] | str) -> list[VehicleRecord]:
    """Each trip through the one trip loader (``sim_harness.vehicle.records``: unit checks,
    data-quality checks and repair, signals), as ``validate vehicle`` reads it."""
    out = []
    for path in [paths] if isinstance(paths, str) else paths:
        trip, sig, _report = load_checked_trip(path)
        out.append(VehicleRecord(trip, sig))
    return out


@dataclass
class VehicleFit:
    """A fitted structure."""

    effects: tuple[str, ...]
    params: VehicleParameters
    n_params: int
    free: tuple[str, ...]
    cal_sse: float = math.nan  # CAL energy-window SSE [W²]
    cal_n_eff: float = 10.0  # effective sample count of the CAL window residual


def _switches(params: VehicleParameters, effects: tuple[str, ...]) -> VehicleParameters:
    kw: dict[str, Any] = {"use_grade": "road_grade" in effects,
                          "use_aux": "auxiliary_load" in effects}
    if "regen_efficiency" in effects and params.regen_efficiency is None:
        kw["regen_efficiency"] = min(1.0, params.drive_efficiency)
    if "regen_efficiency" not in effects:
        kw["regen_efficiency"] = None
    if "auxiliary_load" not in effects:
        kw["aux_base_power_w"] = 0.0
    if "speed_dependent_loss" not in effects:
        kw["road_load_b_n_per_mps"] = 0.0
    return replace(params, **kw)


def _window_parts(recs: list[VehicleRecord]) -> list[tuple[TripSignals, np.ndarray, np.ndarray]]:
    parts = []
    for r in recs:
        win = energy_windows(r.sig)
        if win:
            parts.append((r.sig, np.array([w[0] for w in win]), np.array([w[1] for w in win])))
    return parts


def window_power_residual(p: VehicleParameters,
                          parts: list[tuple[TripSignals, np.ndarray, np.ndarray]]) -> FloatArray:
    """Per window: (∫ (P_wheel − v F) dt − Δ½ (m + m_r) v²) / T [W] (model − needed)."""
    out = []
    for sig, starts, ends in parts:
        v = sig.speed_mps
        pw = (wheel_power_w(p, sig.battery_power_w, sig.aux_power_w)
              - v * (road_load_force_n(p, v, sig.ambient_temp_c) + grade_force_n(p, sig.grade_sin)))
        pw = np.where(v < 0.1, 0.0, pw)
        cum = np.concatenate(([0.0], np.cumsum(pw * sig.dt_s)))
        dur = np.array([float(np.sum(sig.dt_s[s:e])) for s, e in zip(starts, ends, strict=True)])
        work = cum[ends] - cum[starts]
        ke = 0.5 * p.equivalent_mass_kg * (v[ends - 1] ** 2 - v[starts] ** 2)
        out.append((work - ke) / dur)
    return np.concatenate(out) if out else np.zeros(0)


def _window_means(x_by_sig: list[FloatArray],
                  parts: list[tuple[TripSignals, np.ndarray, np.ndarray]]) -> FloatArray:
    out = []
    for x, (sig, starts, ends) in zip(x_by_sig, parts, strict=True):
        cum = np.concatenate(([0.0], np.cumsum(x * sig.dt_s)))
        dur = np.array([float(np.sum(sig.dt_s[s:e])) for s, e in zip(starts, ends, strict=True)])
        out.append((cum[ends] - cum[starts]) / dur)
    return np.concatenate(out) if out else np.zeros(0)


class VehicleProblem:
    """The vehicle instance of :class:`sim_harness.diagnose.core.Problem`."""

    unit = "m/s"
    scale = 1.0
    diagnostic_unit = "W"
    diagnostic_quantity = "power balance per 10 s window (model − needed)"

    def __init__(self, cal: list[VehicleRecord], val: list[VehicleRecord], mass_kg: float,
                 candidates: tuple[str, ...] = CANDIDATES,
                 scores: Sequence[VehicleRecord] = ()) -> None:
        if not cal or not val:
            raise DataError("diagnose vehicle: needs at least one calibration and one "
                            "validation trip")
        self.cal, self.val, self.mass_kg = cal, val, float(mass_kg)
        # the untouched score trips: never fitted on, never used to choose
        self.scores = tuple(scores)
        self._candidates = candidates
        self.model_name = ("vehicle longitudinal model (Falai et al. 2022, eq. 18): flat road, no "
                           "auxiliaries, one efficiency; A, C, m_r, η fitted on CAL")
        self._cal_parts = _window_parts(cal)
        self._val_parts = _window_parts(val)
        if sum(p[1].size for p in self._cal_parts) < 20:
            raise DataError("diagnose vehicle: fewer than 20 energy windows of 10 s in the "
                            "calibration data, expected longer records")
        self._sim_cache: dict[int, list[FloatArray]] = {}

    # ------------------------------------------------------------------ fitting
    def fit(self, effects: tuple[str, ...], start: VehicleFit | None,
            fixed: dict[str, float] | None = None) -> VehicleFit:
        """Energy-window least squares (trf) on CAL; the baseline starts from Falai et al. (2022),
        §2.4.2; the parameters in ``fixed`` (name → value) are held at their value (the
        profile)."""
        from scipy.optimize import least_squares

        fixed = fixed or {}
        if start is None:
            p0 = start_parameters("baseline", self.mass_kg, "diagnosed vehicle")
            # too few coastdown phases: the window fit starts from the default guess
            with contextlib.suppress(DataError):
                p0, _ = identify([r.sig for r in self.cal], p0, fit_temperature=False,
                                 fit_base=False)
        else:
            p0 = start.params
        p0 = _switches(p0, effects)
        fitted = list(BASE_FREE)
        for e in effects:
            fitted.extend(EFFECT_FREE[e])
        held: dict[str, Any] = dict(fixed)
        p0 = replace(p0, **held)
        free = [k for k in fitted if k not in fixed]
        x0 = []
        for k in free:
            val = getattr(p0, k)
            a, b = BOUNDS[k]
            x0.append(min(max(float(val if val is not None else 0.8), a + 1e-9), b - 1e-9))
        parts = self._cal_parts

        def unpack(x: FloatArray) -> VehicleParameters:
            kw: dict[str, Any] = {k: float(v) for k, v in zip(free, x, strict=True)}
            return replace(p0, **kw)

        def residual(x: FloatArray) -> FloatArray:
            return window_power_residual(unpack(x), parts)

        sol = least_squares(residual, x0, bounds=([BOUNDS[k][0] for k in free],
                                                  [BOUNDS[k][1] for k in free]),
                            method="trf", x_scale="jac", tr_solver="lsmr")
        res = residual(sol.x)
        return VehicleFit(effects=effects, params=unpack(sol.x), n_params=len(fitted),
                          free=tuple(fitted), cal_sse=float(np.dot(res, res)),
                          cal_n_eff=effective_samples(res))

    # ------------------------------------------------------------------ sizes with uncertainty
    def effect_intervals(self, fitted: VehicleFit, effect: str) -> dict[str, tuple[float, float]]:
        """95 % profile-likelihood interval (``core.profile_interval``, on the CAL energy
        windows) of each fitted parameter of ``effect``: name → (low, high) in its unit
        (``road_grade`` has none: a switch)."""
        out = {}
        for name in EFFECT_FREE[effect]:
            lo, hi = BOUNDS[name]
            value = min(max(float(getattr(fitted.params, name)), lo), hi)

            def refit_sse(v: float, name: str = name) -> float:
                return self.fit(fitted.effects, fitted, fixed={name: v}).cal_sse

            out[name] = profile_interval(refit_sse, value, lo, hi, False, fitted.cal_sse,
                                         fitted.cal_n_eff)
        return out

    def score_residual(self, fitted: VehicleFit) -> FloatArray | None:
        """measured − model speed on the score trips' valid samples [m/s] (None without)."""
        if not self.scores:
            return None
        return np.concatenate([
            (r.trip.speed_mps - simulate(fitted.params, r.sig, r.trip.speed_mps,
                                         r.trip.restarts).speed_mps)[r.sig.valid > 0.5]
            for r in self.scores])

    # ------------------------------------------------------------------ scoring
    def simulate_val(self, fitted: VehicleFit) -> list[FloatArray]:
        """Simulated speed on each VAL trip (cached per fitted object)."""
        key = id(fitted)
        if key not in self._sim_cache:
            self._sim_cache[key] = [
                simulate(fitted.params, r.sig, r.trip.speed_mps, r.trip.restarts).speed_mps
                for r in self.val]
        return self._sim_cache[key]

    def residual(self, fitted: VehicleFit) -> FloatArray:
        """measured − model speed on the VAL trips' valid samples [m/s]."""
        sims = self.simulate_val(fitted)
        return np.concatenate([(r.trip.speed_mps - s)[r.sig.valid > 0.5]
                               for r, s in zip(self.val, sims, strict=True)])

    def diagnostic_residual(self, fitted: VehicleFit) -> FloatArray:
        """Power balance on the VAL windows [W] (what the regressors are correlated with)."""
        return window_power_residual(fitted.params, self._val_parts)

    def regressors(self, fitted: VehicleFit) -> dict[str, FloatArray]:
        """Window means of the candidate regressors on VAL."""
        parts = self._val_parts
        sigs = [p[0] for p in parts]
        m = self.mass_kg
        regs = {
            "grade power m g sin α · v": [m * GRAVITY_MPS2 * s.grade_sin * s.speed_mps
                                          for s in sigs],
            "auxiliary power P_aux": [s.aux_power_w for s in sigs],
            "regeneration power min(P_batt, 0)": [np.minimum(s.battery_power_w, 0.0)
                                                  for s in sigs],
            "v²": [s.speed_mps**2 for s in sigs],
            "v": [s.speed_mps for s in sigs],
            "v³": [s.speed_mps**3 for s in sigs],
            "battery power P_batt": [s.battery_power_w for s in sigs],
            "ambient temperature": [s.ambient_temp_c for s in sigs],
        }
        return {k: _window_means(v, parts) for k, v in regs.items()}

    def controls(self, fitted: VehicleFit) -> list[FloatArray]:
        """The baseline's sensitivities: v (A), v³ (C), drive power (η)."""
        parts = self._val_parts
        sigs = [p[0] for p in parts]
        return [_window_means([s.speed_mps for s in sigs], parts),
                _window_means([s.speed_mps**3 for s in sigs], parts),
                _window_means([np.maximum(s.battery_power_w, 0.0) for s in sigs], parts)]

    def candidates(self) -> tuple[str, ...]:
        """The effect library."""
        return self._candidates

    def effect_regressor(self, effect: str) -> str:
        """The regressor an effect's evidence is read from."""
        return EFFECT_REGRESSOR[effect]

    def effect_params(self, fitted: VehicleFit, effect: str) -> dict[str, float]:
        """The effect's fitted parameters (road_grade: the switch, as 1.0)."""
        if effect == "road_grade":
            return {"use_grade": 1.0}
        out = {}
        for k in EFFECT_FREE[effect]:
            v = getattr(fitted.params, k)
            out[k] = float(v) if v is not None else math.nan
        if effect == "auxiliary_load":
            out["use_aux"] = 1.0
        return out

    def trip_rows(self, fitted: VehicleFit) -> list[dict[str, Any]]:
        """Per VAL trip: speed RMSE, distance measured/model and error %."""
        rows = []
        for r, s in zip(self.val, self.simulate_val(fitted), strict=True):
            mask = r.sig.valid
            d_meas = distance_km(r.trip.speed_mps, r.sig.dt_s, mask)
            d_model = distance_km(s, r.sig.dt_s, mask)
            e = (r.trip.speed_mps - s)[mask > 0.5]
            rmse = float(np.sqrt(np.mean(e**2)))
            rows.append({"file": r.trip.name, "speed_rmse_mps": round(rmse, 4),
                         "distance_measured_km": round(d_meas, 4),
                         "distance_model_km": round(d_model, 4),
                         "distance_error_pct": round(pct_error(d_model, d_meas), 3)})
        return rows

    def final_parameters(self, fitted: VehicleFit) -> VehicleParameters:
        """The controller's parameter file of the structure."""
        return replace(fitted.params, provenance={
            "source": "powerctl diagnose vehicle",
            "method": "residual loop (docs/diagnose.md): Falai et al. 2022 baseline + "
                      + (", ".join(fitted.effects) or "no effect"),
            "calibration_files": [r.trip.name for r in self.cal],
            "validation_files": [r.trip.name for r in self.val]})

    def export(self, fitted: VehicleFit) -> dict[str, Any]:
        """Parameters and per-trip validation rows."""
        return {"vehicle_parameters": self.final_parameters(fitted).to_dict(),
                "free_parameters": list(fitted.free),
                "validation_trips": self.trip_rows(fitted)}

    def baseline_trip_rows(self, fitted: VehicleFit) -> list[dict[str, Any]]:
        """Alias of :meth:`trip_rows` (for the baseline)."""
        return self.trip_rows(fitted)

    def diagnostic_period_s(self) -> float:
        """Window length of the power-balance residual [s]."""
        return WINDOW_S

    def sample_period_s(self) -> float:
        """Median VAL sample period [s]."""
        return float(np.median(self.val[0].sig.dt_s))
