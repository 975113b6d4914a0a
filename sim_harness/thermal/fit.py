"""Calibration of the tooth network: a few physical scale factors fitted to a measured temperature.

Fitted: the convection coefficient and the heat capacities as multipliers (in log space, bounded to
[0.1, 10]) and an extra stator-hub contact resistance in units of the parameter file's
``contact_typical_m2k_w`` (linear, bounded to [0, 10]; Quilici et al.'s (2026) a priori model has
none, so it starts at the file's value, 0 by default). All three live in the parameter file's
[calibration] table. The model
is the runtime model itself (``MotorThermalModel``), driven by the logged I_rms and coolant
temperature; its sensor node (or ``target_node``) is compared with the logged ``winding_c``. The
``speed_rpm`` column is validated and reported but not used: the controller's model has copper loss
only (Quilici et al. 2026), so speed-dependent losses show up as residual.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.cli_contract import write_text_atomic
from controller.errors import DataError, InputError
from controller.thermal.lptn import FloatArray
from controller.thermal.model import MotorThermalModel
from controller.thermal.params import Calibration, MotorThermalParameters
from controller.thermal.tooth import build_tooth_network

COLUMNS = ("time_s", "i_rms_a", "speed_rpm", "coolant_c", "winding_c")
SCALE_NAMES = ("convection_scale", "contact_scale", "capacitance_scale")
#: Upper bound of the fitted extra contact resistance, in units of contact_typical_m2k_w.
CONTACT_MAX = 10.0


@dataclass(frozen=True)
class ThermalLog:
    """A thermal log: arrays by column name, the file and its sha256."""

    columns: dict[str, FloatArray]
    path: str
    sha256: str

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.columns["time_s"].size)


def read_thermal_csv(path: str | Path) -> ThermalLog:
    """Read and validate a CSV with columns time_s, i_rms_a, speed_rpm, coolant_c, winding_c."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise DataError(
            f"{p}: file not found (expected a CSV with columns {', '.join(COLUMNS)})"
        ) from None
    except OSError as exc:
        raise DataError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise DataError(f"{p}: not a UTF-8 text CSV") from None
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if header is None:
        raise DataError(f"{p}: empty file (expected a header {','.join(COLUMNS)})")
    header = [h.strip() for h in header]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise DataError(
            f"{p}: missing column(s) {', '.join(missing)} (header has {', '.join(header)})"
        )
    pos = {c: header.index(c) for c in COLUMNS}
    data: dict[str, list[float]] = {c: [] for c in COLUMNS}
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        for c in COLUMNS:
            try:
                value = float(row[pos[c]])
            except (IndexError, ValueError):
                cell = row[pos[c]] if pos[c] < len(row) else "<missing>"
                raise DataError(
                    f"{p}: line {line_no}, column {c}: {cell!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise DataError(f"{p}: line {line_no}, column {c}: {value} is not finite")
            data[c].append(value)
    cols = {c: np.asarray(v, dtype=float) for c, v in data.items()}
    if cols["time_s"].size < 10:
        raise DataError(f"{p}: {cols['time_s'].size} samples (expected at least 10)")
    if np.any(np.diff(cols["time_s"]) <= 0.0):
        bad = int(np.argmax(np.diff(cols["time_s"]) <= 0.0)) + 3
        raise DataError(f"{p}: time_s does not increase strictly (line {bad})")
    if np.any(cols["i_rms_a"] < 0.0):
        raise DataError(f"{p}: i_rms_a has negative values (expected RMS current >= 0 A)")
    return ThermalLog(columns=cols, path=str(p), sha256=hashlib.sha256(raw).hexdigest())


def simulate_log(
    params: MotorThermalParameters,
    log: ThermalLog,
    target_node: str | None = None,
    initial_c: float | None = None,
) -> FloatArray:
    """The model's ``target_node`` (default the sensor node) over the log [°C]."""
    network = build_tooth_network(params)
    node = network.index(target_node or network.sensor_node)
    t = log.columns["time_s"]
    i = log.columns["i_rms_a"]
    tc = log.columns["coolant_c"]
    x0 = float(log.columns["winding_c"][0] if initial_c is None else initial_c)
    steps = np.diff(t)
    models: dict[float, MotorThermalModel] = {}
    out = np.empty(t.size)
    x: tuple[float, ...] = (x0,) * network.n_nodes
    out[0] = x0
    for k, dt in enumerate(steps):
        key = round(float(dt), 6)
        model = models.get(key)
        if model is None:
            model = MotorThermalModel(network, key, x0)
            models[key] = model
        model.x = x
        model.step(float(i[k]), float(tc[k]))
        x = model.x
        out[k + 1] = x[node]
    return out


def error_stats(model_c: FloatArray, measured_c: FloatArray) -> dict[str, float]:
    """max |e|, mean |e|, RMSE and mean e (model - measured) in K."""
    e = model_c - measured_c
    return {
        "max_abs_error_c": float(np.max(np.abs(e))),
        "mean_abs_error_c": float(np.mean(np.abs(e))),
        "rmse_c": float(np.sqrt(np.mean(e * e))),
        "mean_error_c": float(np.mean(e)),
    }


@dataclass(frozen=True)
class ThermalFit:
    """Result of :func:`fit_thermal`."""

    calibration: Calibration
    before: dict[str, float]
    after: dict[str, float]
    target_node: str
    n_samples: int
    nfev: int
    prior_k: float

    def to_json(self, log: ThermalLog) -> dict[str, object]:
        """JSON document of ``powerctl fit thermal --json``."""
        return {
            "data": log.path,
            "data_sha256": log.sha256,
            "n_samples": self.n_samples,
            "target_node": self.target_node,
            "scales": {n: getattr(self.calibration, n) for n in SCALE_NAMES},
            "before": self.before,
            "after": self.after,
            "method": "scipy.optimize.least_squares(method='trf'): convection and capacitance "
            "log-scale factors in [0.1, 10], extra contact resistance in [0, 10] x typical",
            "nfev": self.nfev,
            "speed_rpm_used": False,
            "prior_k": self.prior_k,
        }


def fit_thermal(
    params: MotorThermalParameters,
    log: ThermalLog,
    target_node: str | None = None,
    max_samples: int = 4000,
    prior_k: float = 0.1,
) -> ThermalFit:
    """Fit convection and capacitance multipliers and an extra contact resistance (trf).

    Convection and contact resistance are in series between the stator and the coolant, so the data
    mostly fix their sum. A weak prior keeps the split near the a priori values: each e-fold of a
    multiplier (or each typical contact resistance added) away from the start costs as much as
    ``prior_k`` [K] of extra RMS error (0 disables).
    """
    from scipy.optimize import least_squares

    measured = log.columns["winding_c"]
    node = target_node or params.sensor_node
    if node not in build_tooth_network(params).node_names:
        raise InputError(f"--target-node {node!r}: not a node of the network")
    stride = max(1, log.n // max_samples)
    pick = slice(0, None, stride)

    def with_scales(theta: FloatArray) -> MotorThermalParameters:
        # theta[1] = 1 + contact_scale: offset so the relative finite-difference step of
        # least_squares stays well-scaled when the extra contact resistance is near 0
        conv, contact, cap = math.exp(theta[0]), float(theta[1]) - 1.0, math.exp(theta[2])
        contact = contact if contact > 1e-9 else 0.0  # at the bound: no extra resistance
        return params.with_calibration(Calibration(conv, contact, cap))

    def residual(theta: FloatArray) -> FloatArray:
        sim = simulate_log(with_scales(theta), log, node)
        data = (sim - measured)[pick]
        prior = math.sqrt(data.size) * prior_k * (theta - theta0)
        return np.asarray(np.concatenate([data, prior]), dtype=float)

    base = params.calibration
    bound = math.log(10.0)
    theta0 = np.array(
        [
            math.log(base.convection_scale),
            1.0 + min(max(base.contact_scale, 0.0), CONTACT_MAX),
            math.log(base.capacitance_scale),
        ]
    )
    before = error_stats(simulate_log(params, log, node), measured)
    sol = least_squares(
        residual,
        theta0,
        method="trf",
        bounds=([-bound, 1.0, -bound], [bound, 1.0 + CONTACT_MAX, bound]),
        x_scale=0.3,
        diff_step=1e-4,
    )
    fitted = with_scales(np.asarray(sol.x))
    after = error_stats(simulate_log(fitted, log, node), measured)
    return ThermalFit(
        calibration=fitted.calibration,
        before=before,
        after=after,
        target_node=node,
        n_samples=log.n,
        nfev=int(sol.nfev),
        prior_k=prior_k,
    )


def write_calibrated(
    params: MotorThermalParameters, fit: ThermalFit, log: ThermalLog, out: str | Path
) -> None:
    """Copy the motor parameter file with the fitted [calibration] table (and its provenance)."""
    text = Path(params.source_path).read_text(encoding="utf-8")
    # drop the existing [calibration] table (up to the next table header or the end)
    text = re.sub(r"(?ms)^\[calibration\].*?(?=^\[|\Z)", "", text).rstrip() + "\n\n"
    c = fit.calibration
    text += (
        "[calibration]\n"
        f"convection_scale = {c.convection_scale!r}\n"
        f"contact_scale = {c.contact_scale!r}\n"
        f"capacitance_scale = {c.capacitance_scale!r}\n"
        f"fitted_from = {json.dumps(log.path)}\n"
        f'fitted_data_sha256 = "{log.sha256}"\n'
        f'fitted_target_node = "{fit.target_node}"\n'
        'fitted_method = "powerctl fit thermal: scipy least_squares trf (log convection and '
        'capacitance factors, linear extra contact resistance)"\n'
        f"max_abs_error_before_c = {fit.before['max_abs_error_c']:.4f}\n"
        f"max_abs_error_after_c = {fit.after['max_abs_error_c']:.4f}\n"
        f"rmse_before_c = {fit.before['rmse_c']:.4f}\n"
        f"rmse_after_c = {fit.after['rmse_c']:.4f}\n"
    )
    write_text_atomic(out, text)
