"""Motor LPTN diagnosis: the copper-only tooth network and the candidate heat sources/paths.

Baseline: the controller's tooth network (``controller.thermal.build_tooth_network``, copper loss
R(T) I², coolant imposed) with its calibration factors ``convection_scale`` and
``capacitance_scale`` fitted on CAL. Candidates: ``iron_loss`` (k_h, k_e), ``ac_copper_loss``
(k_ac), ``coolant_coupling`` (extra stator–hub contact resistance, the calibration's
``contact_scale``), ``ambient_exchange`` (G_amb, T_amb). Every candidate structure is the
controller's own network: a :class:`MotorThermalParameters` with the candidate's calibration,
``[losses]`` and ``[ambient]`` values (:func:`structure_parameters`), built by
``controller.thermal.losses.build_motor_network``; the per-step iron loss, AC copper factor and
iron share come from its ``ThermalNetwork.losses`` (``controller.thermal.lptn.ExtraLosses``). The
network is discretised by ``controller.thermal.discretise`` (exact ZOH) and stepped
T' = A T + B_q Q + B_b T_b with the heat of every source held over the step at its step-start
value (as ``MotorThermalModel.step``); the sensor node is compared with ``winding_c``.

CSV columns ``time_s, i_rms_a, speed_rpm, coolant_c, winding_c`` (read by
``sim_harness.thermal.fit.read_thermal_csv``); resampled to a uniform ``STEP_S`` grid.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from controller.cli_contract import write_text_atomic
from controller.errors import ConfigError, DataError
from controller.thermal.losses import build_motor_network
from controller.thermal.lptn import ExtraLosses, ThermalNetwork, discretise
from controller.thermal.params import (
    Calibration,
    LossParameters,
    MotorThermalParameters,
    load_motor_thermal_parameters,
)
from sim_harness.diagnose.core import FloatArray

CANDIDATES = ("iron_loss", "ac_copper_loss", "coolant_coupling", "ambient_exchange")
STEP_S = 2.0


@dataclass(frozen=True)
class Spec:
    """A fitted parameter (log space when ``log``)."""

    name: str
    x0: float
    lo: float
    hi: float
    log: bool = False


BASE = (Spec("convection_scale", 1.0, 0.1, 10.0, log=True),
        Spec("capacitance_scale", 1.0, 0.1, 10.0, log=True))
PARAMS: dict[str, tuple[Spec, ...]] = {
    "iron_loss": (Spec("k_h_w_per_hz", 0.05, 0.0, 5.0), Spec("k_e_w_per_hz2", 5e-5, 0.0, 0.01)),
    "ac_copper_loss": (Spec("k_ac_per_hz2", 1e-6, 0.0, 1e-3),),
    "coolant_coupling": (Spec("contact_scale", 0.5, 0.0, 20.0),),
    "ambient_exchange": (Spec("ambient_g_w_k", 0.5, 0.0, 50.0),
                         Spec("ambient_temp_c", 25.0, -20.0, 80.0)),
}
EFFECT_REGRESSOR = {
    "iron_loss": "iron-loss shape p_e f (f electrical)",
    "ac_copper_loss": "I² f²",
    "coolant_coupling": "winding − coolant temperature (model)",
    "ambient_exchange": "winding temperature (model)",
}


@dataclass(frozen=True)
class MotorSetup:
    """Motor thermal parameters and the pole pairs, from the car config."""

    params: MotorThermalParameters
    pole_pairs: int
    config: str


def motor_setup(config_path: str | Path) -> MotorSetup:
    """Load the motor's thermal parameters and ``[motor] pole_pairs`` from the car config."""
    p = Path(config_path)
    params = load_motor_thermal_parameters(p)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read the car config ({exc})") from None
    pp = data.get("motor", {}).get("pole_pairs") if isinstance(data.get("motor"), dict) else None
    if isinstance(pp, bool) or not isinstance(pp, int) or pp < 1:
        raise ConfigError(f"{p}: [motor] pole_pairs = {pp!r}, expected a positive integer "
                          "(needed for the iron-loss frequency)")
    return MotorSetup(params, pp, str(p))


def structure_parameters(setup: MotorSetup, effects: tuple[str, ...],
                         values: dict[str, float]) -> MotorThermalParameters:
    """The motor parameters of a candidate structure: the car's motor file with the fitted
    ``[calibration]`` and, for the effects in ``effects`` only, ``[losses]`` (k_h, k_e, k_ac;
    pole pairs from the car config) and ``[ambient]`` (G_amb, T_amb, on the file's ambient node).
    Effects not in ``effects`` are 0 (the file's own loss coefficients are not used: the baseline
    is copper only)."""
    base = setup.params
    v = values

    def value(effect: str, name: str) -> float:
        return float(v[name]) if effect in effects else 0.0

    ambient = "ambient_exchange" in effects
    losses = LossParameters(
        pole_pairs=setup.pole_pairs,
        k_h_w_per_hz=value("iron_loss", "k_h_w_per_hz"),
        k_e_w_per_hz2=value("iron_loss", "k_e_w_per_hz2"),
        k_ac_per_hz2=value("ac_copper_loss", "k_ac_per_hz2"),
        ambient_conductance_w_k=value("ambient_exchange", "ambient_g_w_k"),
        ambient_temp_c=float(v["ambient_temp_c"]) if ambient else base.losses.ambient_temp_c,
        ambient_node=base.losses.ambient_node,
        source="powerctl diagnose thermal: " + (", ".join(effects) or "copper only"),
    )
    cal = Calibration(v["convection_scale"], value("coolant_coupling", "contact_scale"),
                      v["capacitance_scale"])
    return replace(base.with_calibration(cal), losses=losses)


def per_step(method: Callable[[float], float], speed_rpm: FloatArray) -> FloatArray:
    """An ``ExtraLosses`` method of the speed (``frequency_hz``, ``iron_loss_w``, ``ac_factor``:
    written with ``abs``, ``+`` and ``*`` only) evaluated on a whole speed series [rpm] at once by
    numpy broadcasting: the controller's formula, one value per step."""
    out = np.asarray(method(cast(float, speed_rpm)), dtype=float)
    if out.shape != speed_rpm.shape:
        raise TypeError(f"{method.__qualname__} does not broadcast over a speed series")
    return out


def boundary_temps_c(network: ThermalNetwork, coolant_c: FloatArray) -> FloatArray:
    """Boundary temperatures per step [°C], one column per ``network.boundary_names``: the
    measured coolant and the network's ambient default (``losses.ambient_temp_c``)."""
    cols = []
    for name in network.boundary_names:
        if name == "coolant":
            cols.append(coolant_c)
        elif name == "ambient":
            cols.append(np.full(coolant_c.size, network.losses.ambient_temp_c))
        else:
            raise ConfigError(f"thermal network: boundary {name!r} (expected coolant or ambient)")
    return np.column_stack(cols)


@dataclass(frozen=True)
class ThermalData:
    """A thermal log on a uniform grid."""

    name: str
    time_s: FloatArray
    i_rms_a: FloatArray
    speed_rpm: FloatArray
    coolant_c: FloatArray
    winding_c: FloatArray


def to_uniform(name: str, cols: dict[str, FloatArray], step_s: float = STEP_S) -> ThermalData:
    """Check (strictly increasing time, plausible units) and resample to ``step_s``."""
    t = cols["time_s"]
    if np.any(np.diff(t) <= 0.0):
        k = int(np.argmax(np.diff(t) <= 0.0))
        raise DataError(f"{name}: time_s not strictly increasing at data row {k + 2}")
    if float(np.max(cols["i_rms_a"])) > 5000.0:
        raise DataError(f"{name}: i_rms_a reaches {float(np.max(cols['i_rms_a'])):g}, expected A "
                        "(mA given?)")
    for c in ("coolant_c", "winding_c"):
        if float(np.max(cols[c])) > 250.0:
            raise DataError(f"{name}: {c} reaches {float(np.max(cols[c])):g}, expected °C "
                            "(kelvin given?)")
    grid = np.arange(t[0], t[-1] + 1e-9, step_s)
    if grid.size < 20:
        raise DataError(f"{name}: shorter than 20 steps of {step_s:g} s")
    out = {k: np.interp(grid, t, v) for k, v in cols.items()}
    return ThermalData(name, grid - grid[0], out["i_rms_a"], out["speed_rpm"], out["coolant_c"],
                       out["winding_c"])


def load_thermal_csv(path: str | Path) -> ThermalData:
    """Read a thermal CSV (sim_harness.thermal.fit.read_thermal_csv checks it) and resample."""
    from sim_harness.thermal.fit import read_thermal_csv

    log = read_thermal_csv(path)
    return to_uniform(str(path), dict(log.columns))


def step_loop(ad: FloatArray, bq_b: FloatArray, i2: FloatArray, drive: FloatArray,
              x0: FloatArray) -> FloatArray:
    """T[k+1] = A T[k] + I²[k] (B_q diag(b)) T[k] + drive[k]: node temperatures per step."""
    out = np.empty((i2.size, x0.size))
    x = x0.copy()
    out[0] = x
    for k in range(i2.size - 1):
        x = ad @ x + i2[k] * (bq_b @ x) + drive[k]
        out[k + 1] = x
    return out


@dataclass
class ThermalFit:
    """A fitted structure."""

    effects: tuple[str, ...]
    values: dict[str, float]
    n_params: int


class ThermalProblem:
    """The thermal instance of :class:`sim_harness.diagnose.core.Problem`."""

    unit = "K"
    scale = 1.0

    def __init__(self, cal: ThermalData, val: ThermalData, setup: MotorSetup,
                 candidates: tuple[str, ...] = CANDIDATES) -> None:
        self.cal, self.val, self.setup = cal, val, setup
        self._candidates = candidates
        self.model_name = ("motor LPTN (controller/thermal tooth network), copper loss only; "
                           "convection and capacitance scales fitted on CAL")
        self._cache: dict[int, FloatArray] = {}

    def specs(self, effects: tuple[str, ...]) -> list[Spec]:
        """Fitted parameters of a structure."""
        out = list(BASE)
        for e in effects:
            out.extend(PARAMS[e])
        return out

    def simulate(self, effects: tuple[str, ...], v: dict[str, float],
                 data: ThermalData) -> FloatArray:
        """Sensor-node temperature [°C] of the structure over ``data``: the controller's network
        of :func:`structure_parameters`, every source held over the step at its step-start value
        (copper loss at the step-start temperatures), as ``MotorThermalModel.step``."""
        net = build_motor_network(structure_parameters(self.setup, effects, v))
        lo = net.losses
        d = discretise(net, STEP_S)
        a, b = net.copper_coefficients()
        i2 = data.i_rms_a**2 * per_step(lo.ac_factor, data.speed_rpm)
        drive = i2[:, None] * a[None, :]
        if lo.iron_share:
            share = np.asarray(lo.iron_share, dtype=float)
            drive = drive + per_step(lo.iron_loss_w, data.speed_rpm)[:, None] * share[None, :]
        # constant parts per step: B_q (I² a + Q_fe) + B_b T_b; the R(T) part needs the state
        drive = drive @ d.bq.T + boundary_temps_c(net, data.coolant_c) @ d.bb.T
        x0 = np.full(net.n_nodes, data.winding_c[0])
        sensor = net.index(net.sensor_node)
        return step_loop(d.ad, d.bq * b[None, :], i2, drive, x0)[:, sensor]

    def _unpack(self, specs: list[Spec], x: FloatArray) -> dict[str, float]:
        return {s.name: (math.exp(float(xv)) if s.log else float(xv))
                for s, xv in zip(specs, x, strict=True)}

    def fit(self, effects: tuple[str, ...], start: ThermalFit | None) -> ThermalFit:
        """Least squares (trf) on CAL."""
        from scipy.optimize import least_squares

        specs = self.specs(effects)
        lo = [math.log(s.lo) if s.log else s.lo for s in specs]
        hi = [math.log(s.hi) if s.log else s.hi for s in specs]

        def start_vector(prev: dict[str, float]) -> list[float]:
            x0 = []
            for s, a, bnd in zip(specs, lo, hi, strict=True):
                val = prev.get(s.name, s.x0)
                xv = math.log(val) if s.log else val
                x0.append(min(max(xv, a + 1e-9), bnd - 1e-9))
            return x0

        cal = self.cal

        def residual(x: FloatArray) -> FloatArray:
            return self.simulate(effects, self._unpack(specs, x), cal) - cal.winding_c

        # from the previous structure and from the a priori start: the warm start can sit in
        # a compensating minimum (e.g. convection absorbing a missing heat source)
        starts = [start_vector({} if start is None else start.values)]
        if start is not None and start.effects:
            starts.append(start_vector({}))
        best = None
        for x0 in starts:
            sol = least_squares(residual, x0, bounds=(lo, hi), method="trf", x_scale="jac",
                                tr_solver="lsmr" if len(x0) > 2 else "exact",
                                max_nfev=40 * (len(x0) + 1))
            if best is None or sol.cost < best.cost:
                best = sol
        assert best is not None
        return ThermalFit(effects, self._unpack(specs, best.x), len(specs))

    def candidates(self) -> tuple[str, ...]:
        """The effect library."""
        return self._candidates

    def model_val(self, fitted: ThermalFit) -> FloatArray:
        """Sensor temperature on VAL (cached)."""
        key = id(fitted)
        if key not in self._cache:
            self._cache[key] = self.simulate(fitted.effects, fitted.values, self.val)
        return self._cache[key]

    def residual(self, fitted: ThermalFit) -> FloatArray:
        """measured − model winding temperature on VAL [K]."""
        return np.asarray(self.val.winding_c - self.model_val(fitted), dtype=float)

    def _lowpass(self, x: FloatArray, tau_s: float) -> FloatArray:
        from controller.battery.ecm import first_order_recursion

        g = np.full(x.size, STEP_S / tau_s)
        return first_order_recursion(g, -np.expm1(-g) * x, float(x[0]))

    def regressors(self, fitted: ThermalFit) -> dict[str, FloatArray]:
        """Heat-source shapes low-passed at the network's slow time constant (100 s) on VAL."""
        val = self.val
        f = per_step(ExtraLosses(pole_pairs=self.setup.pole_pairs).frequency_hz, val.speed_rpm)
        model = self.model_val(fitted)
        lp = self._lowpass
        return {
            "iron-loss shape p_e f (f electrical)": lp(f, 100.0),
            "f² (eddy)": lp(f**2, 100.0),
            "I² (copper loss)": lp(val.i_rms_a**2, 100.0),
            "I² f²": lp(val.i_rms_a**2 * f**2, 100.0),
            "winding − coolant temperature (model)": model - val.coolant_c,
            "winding temperature (model)": model,
            "coolant temperature": val.coolant_c,
        }

    def controls(self, fitted: ThermalFit) -> list[FloatArray]:
        """Baseline sensitivities: the copper-loss shape and the coolant temperature."""
        return [self._lowpass(self.val.i_rms_a**2, 100.0), self.val.coolant_c]

    def effect_regressor(self, effect: str) -> str:
        """The regressor the evidence is read from."""
        return EFFECT_REGRESSOR[effect]

    def effect_params(self, fitted: ThermalFit, effect: str) -> dict[str, float]:
        """The effect's fitted values."""
        return {s.name: fitted.values[s.name] for s in PARAMS[effect]}

    def export(self, fitted: ThermalFit) -> dict[str, Any]:
        """Calibration and loss parameters (what config/motors and the runtime LPTN need; see
        :func:`write_motor_file`)."""
        v = fitted.values
        p = structure_parameters(self.setup, fitted.effects, v)
        return {
            "calibration": {"convection_scale": p.calibration.convection_scale,
                            "contact_scale": p.calibration.contact_scale,
                            "capacitance_scale": p.calibration.capacitance_scale},
            "losses": {k: v[k] for k in ("k_h_w_per_hz", "k_e_w_per_hz2", "k_ac_per_hz2")
                       if k in v},
            "ambient": ({"conductance_w_k": p.losses.ambient_conductance_w_k,
                         "temp_c": p.losses.ambient_temp_c, "node": p.losses.ambient_node}
                        if "ambient_exchange" in fitted.effects else None),
            "pole_pairs": self.setup.pole_pairs,
            "config": self.setup.config,
        }

    def sample_period_s(self) -> float:
        """Resampled step [s]."""
        return STEP_S


def _file_sha256(name: str) -> str:
    path = Path(name)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "(not a file)"


def write_motor_file(problem: ThermalProblem, fitted: ThermalFit, out: str | Path) -> Path:
    """Copy the car's motor parameter file with the fitted ``[calibration]``, ``[losses]`` and
    ``[ambient]`` tables of ``fitted`` (:meth:`ThermalProblem.export`; effects not fitted are 0),
    with their provenance (CAL/VAL files and sha256, validation RMSE). ``load_motor_thermal_
    parameters(out)`` then gives the controller's model of the diagnosed structure."""
    model = problem.export(fitted)
    text = Path(problem.setup.params.source_path).read_text(encoding="utf-8")
    for table in ("calibration", "losses", "ambient"):
        # the table's header (any spacing) up to the next table header or the end
        text = re.sub(rf"(?ms)^[ \t]*\[[ \t]*{table}[ \t]*\].*?(?=^[ \t]*\[\[?[^\[\]\n]*\]\]?[ \t]*"
                      rf"(?:#.*)?$|\Z)", "", text)
    c, lo = model["calibration"], model["losses"]
    amb = model["ambient"] or {"conductance_w_k": 0.0,
                               "temp_c": problem.setup.params.losses.ambient_temp_c,
                               "node": problem.setup.params.losses.ambient_node}
    rmse = float(np.sqrt(np.mean(problem.residual(fitted) ** 2)))
    method = ("powerctl diagnose thermal (docs/diagnose.md): copper-only tooth LPTN + "
              + (", ".join(fitted.effects) or "no effect") + ", fitted on CAL")
    files = [problem.cal.name, problem.val.name]
    text = text.rstrip() + "\n\n" + "\n".join([
        "[losses]",
        f"pole_pairs = {int(model['pole_pairs'])}",
        *(f"{k} = {float(lo.get(k, 0.0))!r}"
          for k in ("k_h_w_per_hz", "k_e_w_per_hz2", "k_ac_per_hz2")),
        f"source = {json.dumps(method, ensure_ascii=False)}",
        "",
        "[ambient]",
        f"conductance_w_k = {float(amb['conductance_w_k'])!r}",
        f"temp_c = {float(amb['temp_c'])!r}",
        f"node = {json.dumps(amb['node'], ensure_ascii=False)}",
        "",
        "[calibration]",
        *(f"{k} = {float(c[k])!r}"
          for k in ("convection_scale", "contact_scale", "capacitance_scale")),
        f"fitted_method = {json.dumps(method, ensure_ascii=False)}",
        f"fitted_from = {json.dumps(files, ensure_ascii=False)}",
        f"fitted_data_sha256 = {json.dumps([_file_sha256(f) for f in files])}",
        f"validation_rmse_k = {rmse:.6f}",
        "",
    ])
    path = Path(out)
    write_text_atomic(path, text)
    try:  # what the controller will load: it must load, with the fitted losses
        written = load_motor_thermal_parameters(path)
    except ConfigError as exc:
        raise DataError(f"{path}: the written motor file does not load ({exc}); the car's motor "
                        f"file {problem.setup.params.source_path} has a layout this writer does "
                        "not handle") from None
    if written.losses.k_h_w_per_hz != float(lo.get("k_h_w_per_hz", 0.0)):
        raise DataError(f"{path}: the written motor file does not carry the fitted losses")
    return path
