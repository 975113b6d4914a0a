"""Fit R0, R_k (per SoC knot) and τ_k (constant) to a dynamic drive record, for cells without
a pulse test (Falai et al. (2022) fitted their cell on a driving mission).

Given the OCV curve (CSV ``soc, ocv_v``) and the capacity, the project's cell model
(``controller.battery.ecm.simulate``) is run over the whole record and the parameters minimise
the terminal-voltage error by ``scipy.optimize.least_squares(method="trf")`` with bounds. R0 and
the R_k are tables over ``n_knots`` SoC points (linear interpolation), τ_k one value each;
no temperature dependence (one temperature column). Samples at the lower voltage limit and next
to large current steps are left out of the residual (as in validation).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D
from controller.errors import DataError
from sim_harness.datasets.loaders import CellRecord, read_numeric_csv
from sim_harness.datasets.registry import sha256_of
from sim_harness.identify.hppc import R0_BOUNDS, R_BOUNDS, TAU_BOUNDS, TAU_BOUNDS_1RC
from sim_harness.validate.metrics import limit_mask, step_mask


@dataclass(frozen=True)
class OcvTable:
    """OCV over SoC read from a CSV (``soc`` fraction 0..1 ascending, ``ocv_v``)."""

    soc: np.ndarray
    ocv_v: np.ndarray
    source: Path
    sha256: str


def load_ocv_csv(path: str | Path) -> OcvTable:
    """Read ``soc, ocv_v``; DataError one-liner on a missing file or bad content."""
    p = Path(path)
    _, rows = read_numeric_csv(p, "OCV file", ("soc", "ocv_v"))
    if len(rows) < 2:
        raise DataError(f"{p}: need at least 2 OCV points")
    data = np.asarray(sorted(rows))
    soc, ocv = data[:, 0], data[:, 1]
    if soc[0] < 0.0 or soc[-1] > 1.0:
        raise DataError(f"{p}: soc must be a fraction 0..1 (found {soc[0]:g}..{soc[-1]:g})")
    if np.any(np.diff(soc) <= 0.0):
        raise DataError(f"{p}: soc values must be distinct")
    if np.any(np.diff(ocv) < 0.0):
        raise DataError(f"{p}: ocv_v must not decrease with soc")
    if np.any(ocv <= 0.0):
        raise DataError(f"{p}: ocv_v must be positive numbers")
    return OcvTable(soc=soc, ocv_v=ocv, source=p, sha256=sha256_of(p))


@dataclass(frozen=True)
class DriveFitOptions:
    """Choices of the drive-record route."""

    n_rc: int = 2
    n_knots: int = 5
    voltage_min_v: float = 2.5
    voltage_max_v: float = 4.2
    max_discharge_current_a: float | None = None  # default: largest discharge in the record
    max_charge_current_a: float | None = None  # default: largest charge in the record (≥ 0.1 A)
    nominal_voltage_v: float | None = None
    step_a: float | None = None  # spike mask threshold; default 1 C


def initial_soc_from_rest(ocv: OcvTable, voltage_v: float) -> float:
    """SoC whose OCV equals ``voltage_v`` (the record is assumed to start at rest)."""
    return float(np.interp(voltage_v, ocv.ocv_v, ocv.soc))


def _cell(
    ocv_tab: Table2D, capacity_ah: float, n_rc: int, knots: np.ndarray, x: np.ndarray, o: Any
) -> CellParameters:
    nk = knots.size
    temp = ocv_tab.temp_grid_c
    r0 = Table2D(knots, temp, x[:nk].reshape(-1, 1))
    rs = tuple(
        Table2D(knots, temp, x[nk * (k + 1) : nk * (k + 2)].reshape(-1, 1)) for k in range(n_rc)
    )
    taus = tuple(
        Table2D([0.5], temp, [[math.exp(float(x[nk * (n_rc + 1) + k]))]]) for k in range(n_rc)
    )
    return CellParameters(
        name=o["name"],
        chemistry=o["chemistry"],
        n_rc=n_rc,
        capacity_ah=Table1D(temp, [capacity_ah]),
        ocv_v=ocv_tab,
        r0_ohm=r0,
        r_rc_ohm=rs,
        tau_rc_s=taus,
        voltage_min_v=o["voltage_min_v"],
        voltage_max_v=o["voltage_max_v"],
        max_discharge_current_a=o["max_discharge_current_a"],
        max_charge_current_a=o["max_charge_current_a"],
        nominal_voltage_v=o["nominal_voltage_v"],
        provenance={"source": "drive fit (in progress)", "method": "drive fit"},
    )


def _fixed_fields(record: CellRecord, opt: DriveFitOptions, name: str, chemistry: str
                  ) -> dict[str, Any]:
    """The cell's fields the fit does not touch; current limits default to the record's peaks
    (A, at least 0.1)."""
    discharge = float(max(np.max(record.current_a), 0.1))
    charge = float(max(-np.min(record.current_a), 0.1))
    return {
        "name": name,
        "chemistry": chemistry,
        "voltage_min_v": opt.voltage_min_v,
        "voltage_max_v": opt.voltage_max_v,
        "max_discharge_current_a": opt.max_discharge_current_a or discharge,
        "max_charge_current_a": opt.max_charge_current_a or charge,
        "nominal_voltage_v": opt.nominal_voltage_v,
    }


def _start_and_bounds(record: CellRecord, nk: int, n_rc: int
                      ) -> tuple[list[float], list[float], list[float]]:
    """Start point and bounds of x: R0 and R_k (Ω) on ``nk`` knots, then log tau_k (s)."""
    tau_bounds = TAU_BOUNDS if n_rc == 2 else TAU_BOUNDS_1RC
    x0 = [0.03] * nk
    lo = [R0_BOUNDS[0]] * nk
    hi = [R0_BOUNDS[1]] * nk
    for _k in range(n_rc):
        x0 += [0.01] * nk
        lo += [R_BOUNDS[0]] * nk
        hi += [R_BOUNDS[1]] * nk
    # A branch faster than a few samples is indistinguishable from R0 (and from sampling skew).
    dt_med = float(np.median(np.diff(record.time_s))) if len(record) > 1 else 0.1
    for k in range(n_rc):
        tl, th = tau_bounds[k]
        if k == 0:
            tl = max(tl, 5.0 * dt_med)
        x0.append(math.log(math.sqrt(tl * th)))
        lo.append(math.log(tl))
        hi.append(math.log(th))
    return x0, lo, hi


def _fit_warnings(soc_range: tuple[float, float], x: np.ndarray, lo: list[float],
                  hi: list[float]) -> list[str]:
    """A record covering under half the SoC range; fitted values on a bound."""
    warnings = []
    if soc_range[1] - soc_range[0] < 0.5:
        warnings.append(
            "the record covers less than half of the SoC range: knots outside "
            f"[{soc_range[0]:.2f}, {soc_range[1]:.2f}] are poorly determined"
        )
    at_bound = [k for k in range(len(lo)) if x[k] <= lo[k] + 1e-9 or x[k] >= hi[k] - 1e-9]
    if at_bound:
        warnings.append(f"{len(at_bound)} fitted value(s) on a bound (indices {at_bound})")
    return warnings


def _drive_provenance(record: CellRecord, ocv: OcvTable, capacity_ah: float, soc0: float,
                      n_rc: int, nk: int, temp_c: float, fun: np.ndarray, samples: int,
                      status: tuple[int, int], soc_range: tuple[float, float]) -> dict[str, Any]:
    """What the fitted file records: method, formula, inputs, residuals (mV), SoC covered."""
    rmse = float(np.sqrt(np.mean(fun**2)))
    return {
        "source": f"drive-record fit of {record.source.name}",
        "method": (
            f"{n_rc}RC ECM; OCV and capacity given; R0 and R_k on {nk} SoC knots and constant "
            "tau_k fitted to the terminal voltage of the whole drive record by "
            "least_squares(trf) with bounds, open loop from the initial SoC; samples at the "
            "voltage limit and next to current steps left out; no temperature dependence"
        ),
        "formula": "V = OCV(soc) - R0(soc) i - sum_k v_k; "
        "v_k <- exp(-dt/tau_k) v_k + R_k (1 - exp(-dt/tau_k)) i; soc <- soc - i dt / (3600 Q)",
        "input_files": [
            {"path": str(record.source), "sha256": record.sha256, "role": "drive record"},
            {"path": str(ocv.source), "sha256": ocv.sha256, "role": "OCV(SoC)"},
        ],
        "capacity_ah": capacity_ah,
        "initial_soc": soc0,
        "record_temperature_c_median": temp_c,
        "fit_residuals": {
            "voltage_rmse_mv": round(rmse * 1e3, 3),
            "voltage_max_mv": round(float(np.max(np.abs(fun))) * 1e3, 3),
            "samples": samples,
            "least_squares": {"status": status[0], "nfev": status[1]},
        },
        "soc_range_covered": [round(soc_range[0], 4), round(soc_range[1], 4)],
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def fit_drive(
    record: CellRecord,
    ocv: OcvTable,
    capacity_ah: float,
    soc0: float,
    options: DriveFitOptions | None = None,
    name: str = "cell",
    chemistry: str = "unknown",
    command: str = "",
) -> CellParameters:
    """Parameters that minimise the open-loop voltage error over ``record`` (see module doc)."""
    from scipy.optimize import least_squares

    opt = options or DriveFitOptions()
    if opt.n_rc not in (1, 2):
        raise DataError(f"n_rc must be 1 or 2, got {opt.n_rc}")
    if not capacity_ah > 0.0:
        raise DataError(f"capacity must be > 0 Ah, got {capacity_ah}")
    temp_c = float(np.median(record.temperature_c))
    ocv_tab = Table2D(ocv.soc, [temp_c], ocv.ocv_v.reshape(-1, 1))
    knots = np.linspace(0.0, 1.0, max(2, opt.n_knots))
    nk = knots.size
    n_rc = opt.n_rc
    fixed = _fixed_fields(record, opt, name, chemistry)
    x0, lo, hi = _start_and_bounds(record, nk, n_rc)
    t, i, v = record.time_s, record.current_a, record.voltage_v
    use = limit_mask(t, v, opt.voltage_min_v) & step_mask(i, opt.step_a or capacity_ah)
    if use.sum() < 10 * len(x0):
        raise DataError(f"{record.source}: too few usable samples ({int(use.sum())}) to fit")
    temp = record.temperature_c

    def residual(x: np.ndarray) -> np.ndarray:
        cell = _cell(ocv_tab, capacity_ah, n_rc, knots, x, fixed)
        sim = simulate(cell, t, i, temp, soc0)
        return np.asarray((sim.voltage_v - v)[use])

    sol = least_squares(residual, np.asarray(x0), bounds=(lo, hi), method="trf", x_scale="jac")
    cell = _cell(ocv_tab, capacity_ah, n_rc, knots, sol.x, fixed)
    sim = simulate(cell, t, i, temp, soc0)
    soc_range = (float(np.min(sim.soc)), float(np.max(sim.soc)))
    provenance = _drive_provenance(record, ocv, capacity_ah, soc0, n_rc, nk, temp_c, sol.fun,
                                   int(use.sum()), (int(sol.status), int(sol.nfev)), soc_range)
    if command:
        provenance["command"] = command
    warnings = _fit_warnings(soc_range, sol.x, lo, hi)
    if warnings:
        provenance["warnings"] = warnings
    return dataclasses.replace(cell, provenance=provenance)
