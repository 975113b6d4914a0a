"""Battery ECM diagnosis: the baseline 1RC (or a given parameter file) and the candidate effects.

Every structure is a :class:`controller.battery.CellParameters` (with
:class:`controller.battery.extensions.CellExtensions` where needed) run by
``controller.battery.simulate`` — the model the controller runs, not a correction. Effects and
their parameters (``PARAMS``):

=============================  =====================================================  ===========
effect                         model change                                           parameters
=============================  =====================================================  ===========
ocv_hysteresis                 one-state hysteresis M·h, rate γ (extensions)           M, γ
temperature_dependence         R0, R_j × exp(θ (1/T − 1/T_ref)) as temperature tables  θ [K]
second_rc                      one more RC branch, τ 0.5–300 s                         R, τ
slow_diffusion                 one more RC branch, τ 10³–10⁴ s                         R, τ
current_dependent_resistance   R i → V_ct asinh(R i/V_ct), R0 and the base RC branches  V_ct
charge_direction_resistance    R0 × ρ when charging (extensions)                       ρ
ocv_temperature                OCV + k (T − T_ref) (OCV temperature columns)           k [V/K]
current_sensor_offset          i + b (extensions)                                      b [A]
current_sensor_gain            g · i (extensions)                                      g
capacity_error                 Q × f (capacity table)                                  f
ocv_offset                     OCV + c                                                 c [V]
surface_concentration          OCV at the surface SoC z − Δz, Δz → κ_s i/(3600 Q), τ_s  κ_s, τ_s [s]
                               several temperatures: × exp(E_d/R (1/T − 1/T₂₅))        E_d/R [K]
current_lag                    first-order lag τ_lag of the measured current           τ_lag [s]
charge_direction_ramp          R0 × ρ(z) when charging, ρ falling to ρ_0 at SoC 0      ρ_0
                               from SoC 0.2 (the SoC form of charge_direction_…)
=============================  =====================================================  ===========

CAL and VAL may each be several records (e.g. one drive cycle per ambient temperature): every
record is simulated on its own and the residuals are concatenated. The start SoC of each CAL
record is a fitted parameter (initialised from the OCV at its first sample); the start SoC of
each VAL record is estimated, for each structure, from the rest at its start (the first
``REST_WINDOW_S`` before the current first exceeds C/50; the first ``REST_WINDOW_S`` under load when
the record does not start at rest), the model parameters fixed.

When the CAL records span more than ``MULTI_TEMP_SPAN_K`` of temperature, the added RC branches
(``second_rc``, ``slow_diffusion``) carry an Arrhenius law of their own, R(T) = R exp(θ (1/T −
1/T_ref)) (one more parameter θ, ``TEMP_LAWS``), written as a table over ``TEMP_GRID_C``; from one
temperature θ is not identifiable and the branch is one constant. ``surface_concentration`` gets
its Arrhenius law the same way (``surface_activation_k``, a key of the file's extensions, with
κ_s and τ_s at 25 °C).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from controller.battery.ecm import first_order_recursion, simulate
from controller.battery.ekf import open_loop_branches
from controller.battery.extensions import CellExtensions
from controller.battery.params import CellParameters, parameters_to_dict
from controller.battery.tables import Table1D, Table2D
from controller.errors import DataError
from sim_harness.diagnose.core import (
    FloatArray,
    effective_samples,
    profile_interval,
    record_rmses,
)

CANDIDATES = (
    "ocv_hysteresis",
    "temperature_dependence",
    "second_rc",
    "slow_diffusion",
    "current_dependent_resistance",
    "charge_direction_resistance",
    "ocv_temperature",
    "current_sensor_offset",
    "current_sensor_gain",
    "capacity_error",
    "ocv_offset",
    "surface_concentration",
    "current_lag",
    "charge_direction_ramp",
)

#: Temperature grid of the tables the temperature effects produce [°C].
TEMP_GRID_C = tuple(float(t) for t in range(-30, 65, 5))
REST_WINDOW_S = 120.0
KELVIN = 273.15
#: CAL records whose mean temperatures span more than this get the branches' temperature laws [K].
MULTI_TEMP_SPAN_K = 10.0
#: Effects that, on a given parameter file, also refit its resistance tables (R0 and each RC
#: branch) as one scale factor each (``table_scale_specs``): the surface state acts like one
#: more RC branch in mid SoC, an overpotential the file's tables already hold.
TABLE_SCALED = ("surface_concentration",)
#: Bounds of those scale factors [-].
TABLE_SCALE_BOUNDS = (0.05, 3.0)
#: Effects held as one extension value that a refit replaces (not adds to), by the key that
#: shows a given model holds them (a value other than the neutral one): not candidates on such
#: a model. The sensor corrections (a current lag among them: a sensor chain's lag adds to the
#: model's own), the capacity, the OCV offset and the added branches act on top of the given
#: model instead, and stay candidates.
HELD_BY = {"ocv_hysteresis": "hysteresis_v", "current_dependent_resistance": "ct_voltage_v",
           "charge_direction_resistance": "charge_r0_ratio",
           "surface_concentration": "surface_drop_s",
           "charge_direction_ramp": "charge_r0_ramp_soc"}
#: Parameters whose fit also starts from the middle of their (log) search range.
SECOND_START = ("tau2_s", "hysteresis_rate", "ct_voltage_v", "surface_tau_s")
#: Drift separability: the probe (a current offset of this C-rate, a capacity change of this
#: fraction) and the |cos| of their CAL sensitivities above which the report warns that they are
#: nearly collinear (one Panasonic drive cycle: 0.989–0.994; docs/diagnose.md).
DRIFT_PROBE_C_RATE = 0.01
DRIFT_COSINE_MAX = 0.985


@dataclass(frozen=True)
class ParamSpec:
    """One fitted parameter: start value, bounds, and whether it is fitted in log space."""

    name: str
    x0: float
    lo: float
    hi: float
    log: bool = False


BASE_PARAMS = (
    ParamSpec("r0_ohm", 0.03, 1e-4, 1.0, log=True),
    ParamSpec("r1_ohm", 0.02, 1e-4, 1.0, log=True),
    ParamSpec("tau1_s", 20.0, 1.0, 500.0, log=True),
)

PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "ocv_hysteresis": (ParamSpec("hysteresis_v", 0.01, 0.0, 0.2),
                       ParamSpec("hysteresis_rate", 30.0, 1.0, 2000.0, log=True)),
    "temperature_dependence": (ParamSpec("r_activation_k", 1000.0, -2000.0, 10000.0),),
    "second_rc": (ParamSpec("r2_ohm", 0.005, 1e-5, 1.0, log=True),
                  ParamSpec("tau2_s", 5.0, 0.5, 300.0, log=True)),
    "slow_diffusion": (ParamSpec("r_slow_ohm", 0.01, 1e-5, 1.0, log=True),
                       ParamSpec("tau_slow_s", 2500.0, 1000.0, 10000.0, log=True)),
    "current_dependent_resistance": (ParamSpec("ct_voltage_v", 0.3, 0.005, 5.0, log=True),),
    "charge_direction_resistance": (ParamSpec("charge_r0_ratio", 1.0, 0.2, 5.0, log=True),),
    # |k| ≤ 1 mV/K: a Li-ion cell's entropic coefficient dOCV/dT is a few tenths of a mV/K; a
    # larger k stands in for another effect (a cold cell's resistance falling as it heats)
    "ocv_temperature": (ParamSpec("docv_dt_v_per_k", 0.0, -0.001, 0.001),),
    "current_sensor_offset": (ParamSpec("current_offset_a", 0.0, -5.0, 5.0),),
    "current_sensor_gain": (ParamSpec("current_gain", 1.0, 0.5, 1.5),),
    "capacity_error": (ParamSpec("capacity_factor", 1.0, 0.5, 1.5),),
    "ocv_offset": (ParamSpec("ocv_offset_v", 0.0, -0.2, 0.2),),
    # a fast solid-phase state (the slow one is ``slow_diffusion``): κ_s the charge-time of the
    # steady surface-SoC drop, τ_s its time constant (extensions.py)
    "surface_concentration": (ParamSpec("surface_drop_s", 100.0, 1.0, 2000.0, log=True),
                              ParamSpec("surface_tau_s", 30.0, 5.0, 900.0, log=True)),
    "current_lag": (ParamSpec("current_lag_s", 0.2, 0.01, 2.0, log=True),),
    # ρ_0 at SoC 0, the ratio rising linearly to charge_direction_resistance's ρ (1 without it)
    # at CHARGE_RAMP_SOC: regen near empty does not see the discharge-side rise of the tables
    "charge_direction_ramp": (ParamSpec("charge_r0_ratio_empty", 1.0, 0.2, 5.0, log=True),),
}
#: SoC up to which ``charge_direction_ramp`` ramps the charge ratio [fraction] (fixed).
CHARGE_RAMP_SOC = 0.2
#: Effects whose fitted parameters are extension keys of the cell file under the same names.
END_OF_DISCHARGE_EFFECTS = ("surface_concentration", "current_lag", "charge_direction_ramp")

#: Extra parameters of an effect when CAL spans several temperatures (module docstring).
TEMP_LAWS: dict[str, tuple[ParamSpec, ...]] = {
    "second_rc": (ParamSpec("r2_activation_k", 1000.0, -3000.0, 10000.0),),
    "slow_diffusion": (ParamSpec("r_slow_activation_k", 1000.0, -3000.0, 10000.0),),
    # E_d/R of the surface state's κ_s and τ_s (25 °C values; a file key, extensions.py)
    "surface_concentration": (ParamSpec("surface_activation_k", 2000.0, 0.0, 10000.0),),
}

EFFECT_REGRESSOR = {
    "ocv_hysteresis": "sign of recent current (hysteresis state)",
    "temperature_dependence": "ΔT·I",
    "second_rc": "current low-pass 10 s",
    "slow_diffusion": "current low-pass 1000 s",
    "current_dependent_resistance": "I·|I|",
    "charge_direction_resistance": "charge current min(I, 0)",
    "ocv_temperature": "ΔT",
    "current_sensor_offset": "elapsed time × dOCV/dSoC",
    "current_sensor_gain": "∫I dt × dOCV/dSoC",
    "capacity_error": "∫I dt × dOCV/dSoC",
    "ocv_offset": "dOCV/dSoC",
    "surface_concentration": "current low-pass 30 s × dOCV/dSoC",
    "current_lag": "current step ΔI",
    "charge_direction_ramp": "charge current below SoC 0.2",
}


def table_scale_specs(params: CellParameters) -> tuple[ParamSpec, ...]:
    """One scale factor for R0 (``r0_scale``) and for each RC branch's resistance table
    (``r_rc1_scale`` …) of a given parameter file (``TABLE_SCALED``)."""
    lo, hi = TABLE_SCALE_BOUNDS
    return (ParamSpec("r0_scale", 1.0, lo, hi, log=True),
            *(ParamSpec(f"r_rc{k + 1}_scale", 1.0, lo, hi, log=True)
              for k in range(params.n_rc)))


def scaled_resistances(r0: Table2D, r_rc: list[Table2D],
                       v: dict[str, float]) -> tuple[Table2D, list[Table2D]]:
    """R0 and the RC resistance tables times their scale factors in ``v`` (a missing one: 1)."""
    def scaled(t: Table2D, name: str) -> Table2D:
        return Table2D(t.soc_grid, t.temp_grid_c, np.asarray(t.values) * v.get(name, 1.0))

    return scaled(r0, "r0_scale"), [scaled(t, f"r_rc{k + 1}_scale") for k, t in enumerate(r_rc)]


def fast_branches(params: CellParameters) -> int:
    """Leading RC branches of ``params`` that are not slow branches in the EKF's sense
    (``open_loop_branches`` at the ``slow_diffusion`` search range's lower bound): the ones the
    charge-transfer law drives."""
    slow = open_loop_branches(params, PARAMS["slow_diffusion"][1].lo)
    return next((k for k, is_slow in enumerate(slow) if is_slow), len(slow))


@dataclass(frozen=True)
class CellData:
    """One record in model convention (discharge positive), with its evaluation mask."""

    name: str
    time_s: FloatArray
    current_a: FloatArray
    voltage_v: FloatArray
    temperature_c: FloatArray
    mask: np.ndarray

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.time_s.size)


@dataclass
class BatteryFit:
    """A fitted structure."""

    effects: tuple[str, ...]
    values: dict[str, float]
    n_params: int
    params: CellParameters
    soc0_val: float
    cal_rmse_v: float
    extra: dict[str, Any] = field(default_factory=dict)
    soc0_vals: tuple[float, ...] = ()  # start SoC of every VAL record (first = soc0_val)


def _ocv_slope(ocv: Table2D, soc: FloatArray, temp_c: FloatArray) -> FloatArray:
    eps = 1e-3
    return (ocv.evaluate(soc + eps, temp_c) - ocv.evaluate(soc - eps, temp_c)) / (2 * eps)


class BatteryProblem:
    """The battery instance of :class:`sim_harness.diagnose.core.Problem`."""

    unit = "mV"
    scale = 1e3

    def __init__(self, cal: CellData | Sequence[CellData], val: CellData | Sequence[CellData],
                 ocv_soc: FloatArray | None, ocv_v: FloatArray | None, capacity_ah: float,
                 base_params: CellParameters | None = None,
                 candidates: tuple[str, ...] = CANDIDATES,
                 initial_soc: float | None = None,
                 scores: Sequence[CellData] = ()) -> None:
        self.cals = (cal,) if isinstance(cal, CellData) else tuple(cal)
        self.vals = (val,) if isinstance(val, CellData) else tuple(val)
        # the untouched score records: never fitted on, never used to choose
        self.scores = tuple(scores)
        # effects every structure carries (the baseline is the base model plus these)
        self.base_effects: tuple[str, ...] = ()
        if not self.cals or not self.vals:
            raise DataError("diagnose battery: at least one calibration and one validation record")
        self.cal, self.val = self.cals[0], self.vals[0]
        self.capacity_ah = float(capacity_ah)
        self.base_params = base_params
        self._candidates = candidates
        # known start SoC of every record (e.g. 1.0 after a full charge): then not estimated
        self.initial_soc = initial_soc
        # reference of the temperature effects: the given model's identification temperature
        # when it has one (single temperature column), else the CAL mean
        cal_temps = np.concatenate([c.temperature_c for c in self.cals])
        self.t_ref_c = float(round(np.mean(cal_temps)))
        means = [float(np.mean(c.temperature_c)) for c in self.cals]
        self.multi_temp = max(means) - min(means) > MULTI_TEMP_SPAN_K
        if base_params is not None and base_params.r0_ohm.temp_grid_c.size == 1:
            self.t_ref_c = float(base_params.r0_ohm.temp_grid_c[0])
        self.model_name = ("battery ECM: " + ("given parameter file" if base_params is not None
                                              else "1RC, constant R0, R1, τ1 fitted on CAL"))
        if base_params is None:
            if ocv_soc is None or ocv_v is None:
                raise DataError("diagnose battery: --ocv is required without --params")
            self._ocv0 = Table2D(ocv_soc, [self.t_ref_c], np.asarray(ocv_v).reshape(-1, 1))
        else:
            self._ocv0 = base_params.ocv_v

    @property
    def ocv_table(self) -> Table2D:
        """The baseline's OCV (SoC × temperature) [V]."""
        return self._ocv0

    # ------------------------------------------------------------------ structure → parameters
    def specs(self, effects: tuple[str, ...]) -> list[ParamSpec]:
        """Fitted parameters of a structure (CAL start SoC last)."""
        out: list[ParamSpec] = [] if self.base_params is not None else list(BASE_PARAMS)
        for e in effects:
            out.extend(PARAMS[e])
            if self.multi_temp:
                out.extend(TEMP_LAWS.get(e, ()))
            if e in TABLE_SCALED and self.base_params is not None:
                out.extend(table_scale_specs(self.base_params))
        return out

    def _branch(self, r_ohm: float, tau_s: float,
                activation_k: float | None) -> tuple[Table2D, Table2D]:
        """An added RC branch: constant, or R over ``TEMP_GRID_C`` by its Arrhenius law."""
        if activation_k is None:
            return (Table2D([0.5], [self.t_ref_c], [[r_ohm]]),
                    Table2D([0.5], [self.t_ref_c], [[tau_s]]))
        grid = np.asarray(TEMP_GRID_C)
        r = r_ohm * np.exp(activation_k * (1.0 / (grid + KELVIN) - 1.0 / (self.t_ref_c + KELVIN)))
        return (Table2D([0.5], grid, r.reshape(1, -1)),
                Table2D([0.5], grid, np.full((1, grid.size), tau_s)))

    def build(self, effects: tuple[str, ...], v: dict[str, float]) -> CellParameters:
        """CellParameters (+ extensions) of a structure with parameter values ``v``."""
        bp = self.base_params
        temp_grid = np.asarray(TEMP_GRID_C)
        t_ref_k = self.t_ref_c + KELVIN
        if bp is None:
            one = [0.5]
            tref = [self.t_ref_c]
            r0 = Table2D(one, tref, [[v["r0_ohm"]]])
            r_rc = [Table2D(one, tref, [[v["r1_ohm"]]])]
            tau_rc = [Table2D(one, tref, [[v["tau1_s"]]])]
            cap = Table1D(tref, [self.capacity_ah])
            ocv = self._ocv0
            name, chem = "diagnosed cell", "unknown"
            vmin = float(min(2.5, ocv.values.min()))
            vmax = float(max(4.2, ocv.values.max()))
            imax_d, imax_c = 10.0 * self.capacity_ah, 5.0 * self.capacity_ah
            vnom = None
        else:
            r0, r_rc, tau_rc = bp.r0_ohm, list(bp.r_rc_ohm), list(bp.tau_rc_s)
            cap, ocv = bp.capacity_ah, bp.ocv_v
            name, chem = bp.name, bp.chemistry
            vmin, vmax = bp.voltage_min_v, bp.voltage_max_v
            imax_d, imax_c = bp.max_discharge_current_a, bp.max_charge_current_a
            vnom = bp.nominal_voltage_v
            if "r0_scale" in v:
                r0, r_rc = scaled_resistances(r0, r_rc, v)
        if "second_rc" in effects:
            r_t, tau_t = self._branch(v["r2_ohm"], v["tau2_s"], v.get("r2_activation_k"))
            r_rc.append(r_t)
            tau_rc.append(tau_t)
        if "slow_diffusion" in effects:
            r_t, tau_t = self._branch(v["r_slow_ohm"], v["tau_slow_s"],
                                      v.get("r_slow_activation_k"))
            r_rc.append(r_t)
            tau_rc.append(tau_t)
        if "temperature_dependence" in effects:
            factor = np.exp(v["r_activation_k"] * (1.0 / (temp_grid + KELVIN) - 1.0 / t_ref_k))

            def scaled(t: Table2D) -> Table2D:
                s, tt = np.meshgrid(t.soc_grid, temp_grid, indexing="ij")
                return Table2D(t.soc_grid, temp_grid, t.evaluate(s, tt) * factor[None, :])

            r0 = scaled(r0)
            r_rc = [scaled(t) for t in r_rc]
        if "ocv_temperature" in effects or "ocv_offset" in effects:
            k = v.get("docv_dt_v_per_k", 0.0)
            c = v.get("ocv_offset_v", 0.0)
            # the base's own columns are kept (its OCV may already vary with temperature)
            grid_t = (np.union1d([temp_grid[0], temp_grid[-1]], ocv.temp_grid_c)
                      if "ocv_temperature" in effects else ocv.temp_grid_c)
            s, tt = np.meshgrid(ocv.soc_grid, grid_t, indexing="ij")
            ocv = Table2D(ocv.soc_grid, grid_t,
                          ocv.evaluate(s, tt) + c + k * (tt - self.t_ref_c))
        if "capacity_error" in effects:
            cap = Table1D(cap.temp_grid_c, cap.values * v["capacity_factor"])
        ext_kw: dict[str, Any] = {}
        if "ocv_hysteresis" in effects:
            ext_kw["hysteresis_v"] = v["hysteresis_v"]
            ext_kw["hysteresis_rate"] = v["hysteresis_rate"]
        if "charge_direction_resistance" in effects:
            ext_kw["charge_r0_ratio"] = v["charge_r0_ratio"]
        if "current_dependent_resistance" in effects:
            # R0 and the base model's own fast RC branches (not a slow branch the given file
            # already holds, nor the added ones, appended after them); the exchange currents
            # follow the tables: one V_ct for every temperature
            ext_kw["ct_voltage_v"] = v["ct_voltage_v"]
            ext_kw["ct_rc_branches"] = fast_branches(bp) if bp is not None else 1
        for effect in END_OF_DISCHARGE_EFFECTS:  # their parameters are the file's keys
            if effect in effects:
                ext_kw.update({s.name: v[s.name] for s in PARAMS[effect] + TEMP_LAWS.get(effect, ())
                               if s.name in v})
        if "charge_direction_ramp" in effects:
            ext_kw["charge_r0_ramp_soc"] = CHARGE_RAMP_SOC
        ext = (bp.extensions if bp is not None else None)
        # the sensor corrections act on top of the given model's own (an earlier diagnosis):
        # the offset adds to its offset, the gain multiplies its gain
        given = ext or CellExtensions()
        if "current_sensor_offset" in effects:
            ext_kw["current_offset_a"] = given.current_offset_a + v["current_offset_a"]
        if "current_sensor_gain" in effects:
            ext_kw["current_gain"] = given.current_gain * v["current_gain"]
        if "current_lag" in effects:  # τ_lag adds to the given model's (two lags ≈ one of Στ)
            ext_kw["current_lag_s"] = given.current_lag_s + v["current_lag_s"]
        if ext_kw:
            ext = replace(ext, **ext_kw) if ext is not None else CellExtensions(**ext_kw)
        return CellParameters(
            name=name, chemistry=chem, n_rc=len(r_rc), capacity_ah=cap, ocv_v=ocv, r0_ohm=r0,
            r_rc_ohm=tuple(r_rc), tau_rc_s=tuple(tau_rc), voltage_min_v=vmin,
            voltage_max_v=vmax, max_discharge_current_a=imax_d, max_charge_current_a=imax_c,
            nominal_voltage_v=vnom, extensions=ext,
            provenance={"source": "powerctl diagnose battery", "method": "residual loop"})

    # ------------------------------------------------------------------ start SoC
    def initial_soc_guess(self, data: CellData) -> float:
        """SoC whose OCV (reference temperature) equals the first voltage sample."""
        col = self._ocv0.evaluate(self._ocv0.soc_grid, np.full(self._ocv0.soc_grid.size,
                                                                data.temperature_c[0]))
        return float(np.interp(data.voltage_v[0], col, self._ocv0.soc_grid))

    def _start_window(self, data: CellData) -> slice:
        dt = float(np.median(np.diff(data.time_s)))
        n_win = max(3, int(REST_WINDOW_S / dt))
        busy = np.flatnonzero(np.abs(data.current_a) > self.capacity_ah / 50.0)
        first = int(busy[0]) if busy.size else data.n
        if first >= 3:
            return slice(0, min(first, n_win))
        return slice(0, min(data.n, n_win))

    def estimate_soc0(self, params: CellParameters, data: CellData) -> float:
        """Start SoC of ``data`` for a fixed model (module docstring)."""
        from scipy.optimize import least_squares

        if self.initial_soc is not None:
            return self.initial_soc
        w = self._start_window(data)
        t, i, temp, vm = (data.time_s[w], data.current_a[w], data.temperature_c[w],
                          data.voltage_v[w])

        def res(x: FloatArray) -> FloatArray:
            return simulate(params, t, i, temp, float(x[0])).voltage_v - vm

        x0 = min(max(self.initial_soc_guess(data), 0.01), 1.09)
        sol = least_squares(res, [x0], bounds=([-0.1], [1.2]), method="trf")
        return float(sol.x[0])

    # ------------------------------------------------------------------ fitting
    def _soc0_names(self) -> list[str]:
        """Names of the fitted CAL start SoCs: ``soc0_cal`` (first record), ``soc0_cal_2`` …;
        none when the start SoC is given."""
        if self.initial_soc is not None:
            return []
        return ["soc0_cal"] + [f"soc0_cal_{k + 1}" for k in range(1, len(self.cals))]

    def _unpack(self, specs: list[ParamSpec], x: FloatArray) -> dict[str, float]:
        out = {}
        names = self._soc0_names()
        n_struct = len(x) - len(names)
        for s, xv in zip(specs, x[:n_struct], strict=True):
            out[s.name] = float(math.exp(xv)) if s.log else float(xv)
        for name, xv in zip(names, x[n_struct:], strict=True):
            out[name] = float(xv)
        return out

    def cal_start_socs(self, fitted: BatteryFit) -> list[float]:
        """Start SoC of every CAL record of a fit."""
        return self._cal_soc0(fitted.values)

    def _cal_soc0(self, v: dict[str, float]) -> list[float]:
        """Start SoC of every CAL record (fitted, or the given one)."""
        if self.initial_soc is not None:
            return [self.initial_soc] * len(self.cals)
        return [v[name] for name in self._soc0_names()]

    def fit(self, effects: tuple[str, ...], start: BatteryFit | None,
            fixed: dict[str, float] | None = None) -> BatteryFit:
        """Least squares (trf) on CAL: structure parameters and the CAL start SoC; the
        parameters in ``fixed`` (name → value) are held at their value (the profile)."""
        from scipy.optimize import least_squares

        fixed = fixed or {}
        effects = tuple(dict.fromkeys((*self.base_effects, *effects)))
        specs = self.specs(effects)
        prev = start.values if start is not None else {}
        x0, lo, hi = [], [], []
        for s in specs:
            val = fixed.get(s.name, prev.get(s.name, s.x0))
            a, b = (math.log(s.lo), math.log(s.hi)) if s.log else (s.lo, s.hi)
            xv = math.log(val) if s.log else val
            x0.append(min(max(xv, a + 1e-9), b - 1e-9))
            lo.append(a)
            hi.append(b)
        soc_names = self._soc0_names()
        for name, rec in zip(soc_names, self.cals[:len(soc_names)], strict=True):
            soc0 = prev.get(name, self.initial_soc_guess(rec))
            x0.append(min(max(soc0, -0.05), 1.15))
            lo.append(-0.1)
            hi.append(1.2)
        cals = self.cals
        n_mask = sum(int(c.mask.sum()) for c in cals)
        # the free coordinates: every one but the fixed parameters'
        free = np.asarray([k >= len(specs) or specs[k].name not in fixed
                           for k in range(len(x0))], dtype=bool)
        x_all = np.asarray(x0)

        def full(xf: FloatArray) -> FloatArray:
            x = x_all.copy()
            x[free] = xf
            return x

        def residual(xf: FloatArray) -> FloatArray:
            v = self._unpack(specs, full(xf))
            p = self.build(effects, v)
            parts = []
            for soc0, cal in zip(self._cal_soc0(v), cals, strict=True):
                sim = simulate(p, cal.time_s, cal.current_a, cal.temperature_c, soc0)
                parts.append((sim.voltage_v - cal.voltage_v)[cal.mask])
            return np.concatenate(parts)

        x0f = x_all[free]
        lof, hif = np.asarray(lo)[free], np.asarray(hi)[free]
        best_x, best_cost = x0f, math.inf
        starts = [x0f]
        # time constants and rates: try a second start (log space) — local minima are common
        free_specs = [s for s in specs if s.name not in fixed]
        for k, s in enumerate(free_specs):
            if s.name in SECOND_START and s.name not in prev:
                alt = x0f.copy()
                alt[k] = 0.5 * (lof[k] + hif[k])
                starts.append(alt)
        if not x0f.size:  # nothing to fit (given model, given start SoC): score it as it is
            r = residual(np.zeros(0))
            best_cost, starts = 0.5 * float(np.dot(r, r)), []
            best_x = np.zeros(0)
        for xs in starts:
            sol = least_squares(residual, xs, bounds=(lof, hif), method="trf", x_scale="jac",
                                tr_solver="lsmr" if len(xs) > 2 else "exact",
                                max_nfev=60 * (len(xs) + 1))
            if sol.cost < best_cost:
                best_x, best_cost = sol.x, sol.cost
        values = self._unpack(specs, full(best_x))
        params = self.build(effects, values)
        soc0_vals = tuple(self.estimate_soc0(params, rec) for rec in self.vals)
        rmse = float(np.sqrt(2.0 * best_cost / max(1, n_mask)))
        extra: dict[str, Any] = {"cal_n_eff": effective_samples(residual(best_x))}
        return BatteryFit(effects=effects, values=values, n_params=len(specs) + len(soc_names),
                          params=params, soc0_val=soc0_vals[0], cal_rmse_v=rmse,
                          soc0_vals=soc0_vals, extra=extra)

    # ------------------------------------------------------------------ identifiability
    def drift_cosine(self, fitted: BatteryFit) -> float:
        """|cos| between what a current offset and what a capacity error do to the CAL voltage
        (finite-difference sensitivities at ``fitted``, records concatenated): near 1, the CAL
        records cannot tell the two apart (elapsed time and discharged charge proportional)."""
        q = self.capacity_ah
        base_ext = fitted.params.extensions or CellExtensions()
        shifted_i = replace(fitted.params, extensions=replace(
            base_ext, current_offset_a=base_ext.current_offset_a + DRIFT_PROBE_C_RATE * q))
        cap = fitted.params.capacity_ah
        shifted_q = replace(fitted.params, capacity_ah=Table1D(
            cap.temp_grid_c, cap.values * (1.0 - DRIFT_PROBE_C_RATE)))
        d_off, d_cap = [], []
        for soc0, cal in zip(self._cal_soc0(fitted.values), self.cals, strict=True):
            v0 = simulate(fitted.params, cal.time_s, cal.current_a, cal.temperature_c, soc0)
            vi = simulate(shifted_i, cal.time_s, cal.current_a, cal.temperature_c, soc0)
            vq = simulate(shifted_q, cal.time_s, cal.current_a, cal.temperature_c, soc0)
            d_off.append((vi.voltage_v - v0.voltage_v)[cal.mask])
            d_cap.append((vq.voltage_v - v0.voltage_v)[cal.mask])
        a, b = np.concatenate(d_off), np.concatenate(d_cap)
        den = math.sqrt(float(np.dot(a, a)) * float(np.dot(b, b)))
        return abs(float(np.dot(a, b))) / den if den > 0 else 1.0

    def identifiability(self, fitted: BatteryFit) -> list[str]:
        """Notes on effects the CAL records cannot tell apart (empty when none)."""
        notes = []
        cos = self.drift_cosine(fitted)
        if cos > DRIFT_COSINE_MAX:
            notes.append(
                f"current_sensor_offset vs capacity_error/current_sensor_gain: nearly collinear "
                f"on the calibration records (their CAL voltage sensitivities have |cos| = "
                f"{cos:.4f} > {DRIFT_COSINE_MAX}: elapsed time and discharged charge nearly "
                "proportional); a fit of either absorbs part of the other, so read their sizes "
                "with their intervals — a calibration record with another mean current (or "
                "rests) separates them")
        return notes

    # ------------------------------------------------------------------ sizes with uncertainty
    def effect_intervals(self, fitted: BatteryFit, effect: str) -> dict[str, tuple[float, float]]:
        """95 % profile-likelihood interval of each parameter of ``effect`` on CAL (module
        docstring): name → (low, high), in the parameter's unit."""
        return {s.name: self._profile(fitted, s) for s in PARAMS[effect]}

    def _profile(self, fitted: BatteryFit, spec: ParamSpec) -> tuple[float, float]:
        """``core.profile_interval`` of ``spec`` on CAL (the other parameters and the CAL start
        SoC refitted at every trial value)."""
        n_cal = sum(int(c.mask.sum()) for c in self.cals)

        def refit_sse(value: float) -> float:
            return n_cal * self.fit(fitted.effects, fitted,
                                    fixed={spec.name: value}).cal_rmse_v ** 2

        return profile_interval(refit_sse, fitted.values[spec.name], spec.lo, spec.hi, spec.log,
                                n_cal * fitted.cal_rmse_v ** 2,
                                float(fitted.extra.get("cal_n_eff", 10.0)))

    # ------------------------------------------------------------------ loop interface
    def candidates(self) -> tuple[str, ...]:
        """The effect library (fixed vocabulary), less the effects every structure carries and
        those the given model already holds whose fit would replace its values rather than
        add to them (``HELD_BY``: e.g. a model diagnosed earlier with a surface state)."""
        ext = self.base_params.extensions if self.base_params is not None else None
        neutral = CellExtensions()
        held = {e for e, key in HELD_BY.items()
                if ext is not None and getattr(ext, key) != getattr(neutral, key)}
        return tuple(e for e in self._candidates if e not in self.base_effects and e not in held)

    def simulate_val(self, fitted: BatteryFit) -> list[Any]:
        """Model run on every VAL record."""
        soc0s = fitted.soc0_vals or (fitted.soc0_val,)
        return [simulate(fitted.params, val.time_s, val.current_a, val.temperature_c, s0)
                for val, s0 in zip(self.vals, soc0s, strict=True)]

    def residual(self, fitted: BatteryFit) -> FloatArray:
        """measured − model on the VAL evaluation masks [V] (records concatenated)."""
        sims = self.simulate_val(fitted)
        return np.concatenate([np.asarray((val.voltage_v - sim.voltage_v)[val.mask], dtype=float)
                               for val, sim in zip(self.vals, sims, strict=True)])

    def validation_record_sizes(self) -> list[int]:
        """Samples of each VAL record in ``residual`` (its evaluation mask), in order."""
        return [int(np.count_nonzero(val.mask)) for val in self.vals]

    def score_residual(self, fitted: BatteryFit) -> FloatArray | None:
        """measured − model on the score records [V] (their start SoC estimated like VAL's, the
        model fixed); None without score records."""
        if not self.scores:
            return None
        parts = []
        for rec in self.scores:
            sim = simulate(fitted.params, rec.time_s, rec.current_a, rec.temperature_c,
                           self.estimate_soc0(fitted.params, rec))
            parts.append(np.asarray((rec.voltage_v - sim.voltage_v)[rec.mask], dtype=float))
        return np.concatenate(parts)

    def regressors(self, fitted: BatteryFit) -> dict[str, FloatArray]:
        """Candidate regressors on VAL (evaluation masks applied, records concatenated)."""
        sims = self.simulate_val(fitted)
        per = [self._regressors_of(fitted, val, sim)
               for val, sim in zip(self.vals, sims, strict=True)]
        return {k: np.concatenate([p[k] for p in per]) for k in per[0]}

    def _regressors_of(self, fitted: BatteryFit, val: CellData, sim: Any) -> dict[str, FloatArray]:
        t, i, temp = val.time_s, val.current_a, val.temperature_c
        dt = np.diff(t, prepend=t[0])
        q = self.capacity_ah
        slope = _ocv_slope(fitted.params.ocv_v, sim.soc, temp)
        ah = np.cumsum(i * dt) / 3600.0

        def lowpass(tau: float) -> FloatArray:
            g = dt / tau
            return first_order_recursion(g, -np.expm1(-g) * i, 0.0)

        h_ext = CellExtensions(hysteresis_v=1.0, hysteresis_rate=30.0)
        from controller.battery.extensions import hysteresis_vectorised

        h = hysteresis_vectorised(h_ext, dt, i, np.full(i.size, q))
        d_t = temp - self.t_ref_c
        regs = {
            "current I": i,
            "charge current min(I, 0)": np.minimum(i, 0.0),
            "I·|I|": i * np.abs(i),
            "sign of recent current (hysteresis state)": h,
            "current low-pass 10 s": lowpass(10.0),
            "current low-pass 100 s": lowpass(100.0),
            "current low-pass 1000 s": lowpass(1000.0),
            "SoC": sim.soc,
            "dOCV/dSoC": slope,
            "∫I dt × dOCV/dSoC": ah * slope,
            "elapsed time × dOCV/dSoC": (t - t[0]) * slope,
            "ΔT": d_t,
            "ΔT·I": d_t * i,
            "current low-pass 30 s × dOCV/dSoC": lowpass(30.0) * slope,
            "current step ΔI": np.diff(i, prepend=i[0]),
            "charge current below SoC 0.2": np.minimum(i, 0.0) * np.maximum(
                1.0 - sim.soc / CHARGE_RAMP_SOC, 0.0),
        }
        return {k: np.asarray(v[val.mask], dtype=float) for k, v in regs.items()}

    def controls(self, fitted: BatteryFit) -> list[FloatArray]:
        """The baseline's own sensitivities: I (R0) and I low-passed at τ1 (R1)."""
        tau1 = float(fitted.params.tau_rc_s[0].values.mean())
        cur, low = [], []
        for val in self.vals:
            t, i = val.time_s, val.current_a
            dt = np.diff(t, prepend=t[0])
            g = dt / tau1
            lp = first_order_recursion(g, -np.expm1(-g) * i, 0.0)
            cur.append(i[val.mask])
            low.append(lp[val.mask])
        return [np.concatenate(cur), np.concatenate(low)]

    def effect_regressor(self, effect: str) -> str:
        """The regressor an effect's evidence is read from."""
        return EFFECT_REGRESSOR[effect]

    def effect_params(self, fitted: BatteryFit, effect: str) -> dict[str, float]:
        """The fitted values of the effect's parameters (with its temperature law when fitted)."""
        specs = PARAMS[effect] + TEMP_LAWS.get(effect, ())
        return {s.name: fitted.values[s.name] for s in specs if s.name in fitted.values}

    def export(self, fitted: BatteryFit) -> dict[str, Any]:
        """The controller's parameter file of the structure, plus the fitted values."""
        return {
            "values": {k: round(v, 9) for k, v in fitted.values.items()},
            "soc0_validation": round(fitted.soc0_val, 6),
            "soc0_validation_records": [round(s, 6) for s in
                                        (fitted.soc0_vals or (fitted.soc0_val,))],
            "calibration_records": [c.name for c in self.cals],
            "validation_records": [v.name for v in self.vals],
            "score_records": [r.name for r in self.scores],
            "validation_records_rmse_mv": self._record_rmse_mv(fitted),
            "reference_temp_c": self.t_ref_c,
            "cal_rmse_mv": round(1e3 * fitted.cal_rmse_v, 4),
            "cell_parameters": parameters_to_dict(fitted.params),
        }

    def _record_rmse_mv(self, fitted: BatteryFit) -> list[float]:
        """Validation RMSE of each VAL record [mV] (evaluation mask)."""
        return [round(1e3 * r, 3) for r in record_rmses(self, self.residual(fitted))]

    def sample_period_s(self) -> float:
        """Median VAL sample period [s]."""
        return float(np.median(np.diff(self.val.time_s)))
