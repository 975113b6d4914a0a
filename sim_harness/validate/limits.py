"""How far the published battery limits can be trusted on a measured cell record.

The record runs through the controller's own :class:`BatteryEstimator` (a 1s1p pack of the cell
file, the config's EKF settings), started 20 SoC points high at sample 0 and restarted 20 points
high mid-record (the first sample under load after the middle of the evaluated span, as
``validate battery``). At every ``tick_stride``-th estimator tick t of the evaluated span and each
configured horizon H, over the window (t, t + H]:

* (a) **horizon error**: the cell model (``controller.battery.ecm.simulate``, extensions included)
  stepped open loop from the EKF's state at t under the *measured* current; the error is model −
  measured at the window's last sample;
* (b) **what the limit assumes**: the limit solver's constant-current prediction
  (:meth:`BatteryHorizonSolver.prediction`, the two points the solve checks) at the window's mean
  current, on windows whose measured current stays within ±``constant_band`` of its mean (mean
  magnitude at least ``min_current_a``);
* the **margin** the limit uses at that state: k·σ_V at the window's end (the OCV shift over k
  SoC σ at the SoC reached under the window's mean current and the cell file's model-error term
  at that current's magnitude, :func:`controller.limits.battery_limits.margin_v`);
* the horizon's discharge current limit at t (unslewed, the limit calculator's own, from the
  EKF's state), to show what the margin costs;
* a window is *optimistic* when its predicted minimum voltage exceeds the measured minimum by more
  than the margin; a window is *covered* when its last measured voltage is at or above predicted −
  margin (coverage = share of covered windows, nominal = Φ(k) for a Gaussian error).

Samples outside the validation mask (at the tester's cut-off and the rest after it) are not used
as window ends or starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.params import CellParameters
from controller.config.settings import Settings
from controller.limits.battery_limits import margin_v
from controller.limits.calculator import PackInputs, PredictiveLimitCalculator
from controller.limits.reasons import Reason
from controller.runtime.battery_estimator import BatteryEstimator
from sim_harness.datasets.loaders import CellRecord
from sim_harness.validate.runner import ValidationOptions, mid_start_index, open_loop

#: Per-window arrays kept per horizon (pooled over files for the summary and the calibration).
FIELDS = (
    "tick",  # sample index of t
    "time_s",  # time of t [s]
    "current_a",  # |mean measured current| over the window [A]: the margin's current
    "soc_ref",  # reference SoC at t
    "soc_est",  # EKF SoC at t
    "temp_c",  # cell temperature at t
    "err_v",  # (a) model − measured at the window's end
    "pred_min_v",  # (a) predicted minimum over the window
    "meas_min_v",  # measured minimum over the window
    "ocv_shift_v",  # |OCV shift| at the window's end SoC over k EKF SoC σ
    "margin_v",  # k·σ_V the limit uses
    "const",  # (b) the window's current is constant within the band
    "cc_err_v",  # (b) solver prediction − measured at the window's end (nan if not const)
    "cc_pred_min_v",  # (b) min of the solver's two points
    "cc_margin_v",  # (b) the margin at the mean current
    "discharge_limit_a",  # the horizon's unslewed discharge current limit at t [A, cell]
)


@dataclass(frozen=True)
class LimitsOptions:
    """Protocol settings of ``validate limits`` (defaults are the documented protocol)."""

    tick_stride: int = 1  # every n-th estimator tick starts a window
    constant_band: float = 0.10  # (b): |i − mean| ≤ band · |mean| over the window
    min_current_a: float = 0.5  # (b): |mean| at least this [A, cell]
    low_soc: float = 0.2  # low_soc_*: reference SoC below this
    soc_offset: float = 0.20  # the EKF starts this far above the reference SoC
    measurement_chain: bool = True
    initial_soc: float | None = None


def cell_pack_settings(settings: Settings, cell: CellParameters) -> Settings:
    """The config's limit and EKF settings applied to a 1s1p pack of ``cell``: pack bounds and
    maxima are the cell's, the SoC window and every other limit setting as configured."""
    b = replace(
        settings.battery,
        n_series=1,
        n_parallel=1,
        pack_voltage_min_v=cell.voltage_min_v,
        pack_voltage_nominal_v=cell.nominal_voltage_v
        or 0.5 * (cell.voltage_min_v + cell.voltage_max_v),
        pack_voltage_max_v=cell.voltage_max_v,
        capacity_ah=cell.capacity_ah(25.0),
        voltage_valid_min_v=0.0,
    )
    lim = replace(
        settings.limits,
        pack_discharge_max_a=cell.max_discharge_current_a,
        pack_charge_max_a=cell.max_charge_current_a,
    )
    return replace(settings, battery=b, limits=lim)


def nominal_coverage_pct(k: float) -> float:
    """One-sided Gaussian coverage of ``V ≥ predicted − k·σ`` [%]: 100·Φ(k)."""
    return 100.0 * 0.5 * (1.0 + math.erf(k / math.sqrt(2.0)))


@dataclass
class EstimatorTrace:
    """The estimator's state after each sample (cell level)."""

    soc: np.ndarray
    soc_sigma: np.ndarray
    v_rc_v: np.ndarray  # (n_rc, N)
    restart: int  # sample of the mid-record restart
    surface_soc_drop: np.ndarray | None = None  # Δz of the surface state (None: all 0)


def run_estimator(
    settings: Settings, cell: CellParameters, record: CellRecord, soc_ref: np.ndarray, mid: int,
    soc_offset: float,
) -> EstimatorTrace:
    """The controller's estimator on the record: from sample 0 and again from ``mid``, each
    started ``soc_offset`` above the reference SoC (the state after each sample)."""
    n = len(record)
    n_rc = cell.n_rc
    soc = np.full(n, np.nan)
    sig = np.full(n, np.nan)
    vrc = np.full((n_rc, n), np.nan)
    dz = np.zeros(n)
    t = record.time_s.tolist()
    i = record.current_a.tolist()
    v = record.voltage_v.tolist()
    temp = record.temperature_c.tolist()
    for start, stop in ((0, mid), (mid, n)):
        if stop <= start:
            continue
        soc0 = min(1.0, max(0.0, float(soc_ref[start]) + soc_offset))
        s = replace(settings, battery=replace(settings.battery, initial_soc_fraction=soc0))
        est = BatteryEstimator(s, cell)
        est.update(i[start], v[start], True, temp[start], 0.0)  # starts the filter
        ekf = est.ekf
        assert ekf is not None
        out_soc, out_sig = [0.0] * (stop - start), [0.0] * (stop - start)
        out_v = [[0.0] * (stop - start) for _ in range(n_rc)]
        out_dz = [0.0] * (stop - start)
        for m in range(start, stop):
            if m > start:
                est.update(i[m], v[m], True, temp[m], t[m] - t[m - 1])
            x = ekf.x
            out_soc[m - start] = x[0]
            out_sig[m - start] = est.soc_sigma
            for k in range(n_rc):
                out_v[k][m - start] = x[k + 1]
            out_dz[m - start] = ekf.surface_soc_drop
        soc[start:stop] = out_soc
        dz[start:stop] = out_dz
        sig[start:stop] = out_sig
        vrc[:, start:stop] = out_v
    return EstimatorTrace(soc, sig, vrc, mid, dz)


@dataclass
class RecordWindows:
    """Per-horizon window arrays of one record (keys: :data:`FIELDS`)."""

    file: str
    temperature_c: float
    sha256: str
    dataset: str | None
    horizons: dict[float, dict[str, np.ndarray]] = field(default_factory=dict)


def record_windows(
    cell: CellParameters,
    settings: Settings,
    record: CellRecord,
    options: LimitsOptions | None = None,
) -> RecordWindows:
    """Run the record through the estimator and score every window (module docstring)."""
    opt = options or LimitsOptions()
    pack = cell_pack_settings(settings, cell)
    k = pack.limits.soc_sigma_k
    horizons = [float(h) for h in pack.limits.horizons_s]
    run = open_loop(
        cell,
        record,
        ValidationOptions(initial_soc=opt.initial_soc, measurement_chain=opt.measurement_chain),
    )
    rec, soc_ref, mask = run.record, run.soc_ref, run.mask
    base = ValidationOptions()
    mid = mid_start_index(rec, mask, base.load_current_a)
    trace = run_estimator(pack, cell, rec, soc_ref, mid, opt.soc_offset)
    calculator = PredictiveLimitCalculator(pack, cell)
    solver = calculator.solver
    pack_in = PackInputs(fault=Reason.NONE, v_rc_v=[0.0] * cell.n_rc)
    t, cur, volt, temp = rec.time_s, rec.current_a, rec.voltage_v, rec.temperature_c
    n = t.size
    h_max = max(horizons)
    ends = {h: np.searchsorted(t, t + h - 1e-6) for h in horizons}
    last = np.minimum(ends[h_max], n - 1)
    rows: dict[float, dict[str, list[float]]] = {h: {f: [] for f in FIELDS} for h in horizons}
    csum = np.concatenate(([0.0], np.cumsum(cur)))
    for start in range(0, n - 1, max(1, opt.tick_stride)):
        if not mask[start] or not math.isfinite(trace.soc[start]):
            continue
        stop = int(last[start])
        if stop <= start:
            continue
        soc0 = float(trace.soc[start])
        vrc0 = [float(x) for x in trace.v_rc_v[:, start]]
        dz0 = 0.0 if trace.surface_soc_drop is None else float(trace.surface_soc_drop[start])
        sigma = float(trace.soc_sigma[start])
        sim = simulate(
            cell, t[start : stop + 1], cur[start : stop + 1], temp[start : stop + 1], soc0, vrc0,
            surface_drop0=dz0,
        )
        pred = sim.voltage_v
        temp0 = float(temp[start])
        pack_in.soc, pack_in.soc_sigma, pack_in.v_rc_v = soc0, sigma, vrc0
        pack_in.surface_soc_drop, pack_in.model_temp_c = dz0, temp0
        pack_in.cell_temp_max_c = pack_in.cell_temp_min_c = temp0
        dis_limits = calculator.compute(pack_in, [], 1e6, True).horizon_discharge_a
        for h_index, h in enumerate(horizons):
            end = int(ends[h][start])
            if end >= n or end <= start or not mask[end] or t[end] - t[start] > h + 1.0:
                continue
            j = end - start
            seg = cur[start + 1 : end + 1]
            i_mean = float((csum[end + 1] - csum[start + 1]) / j)
            v_start, v_end, _, shift_end = solver.prediction(
                soc0, temp0, vrc0, i_mean, h, k * sigma, dz0
            )
            shift_end = abs(shift_end)
            margin = margin_v(shift_end, k, solver.model_sigma_v(soc0, temp0, h, i_mean))
            const = abs(i_mean) >= opt.min_current_a and bool(
                np.all(np.abs(seg - i_mean) <= opt.constant_band * abs(i_mean))
            )
            r = rows[h]
            r["tick"].append(float(start))
            r["time_s"].append(float(t[start]))
            r["current_a"].append(abs(i_mean))
            r["discharge_limit_a"].append(dis_limits[h_index])
            r["soc_ref"].append(float(soc_ref[start]))
            r["soc_est"].append(soc0)
            r["temp_c"].append(temp0)
            r["err_v"].append(float(pred[j] - volt[end]))
            r["pred_min_v"].append(float(pred[1 : j + 1].min()))
            meas_min = float(volt[start + 1 : end + 1].min())
            r["meas_min_v"].append(meas_min)
            r["ocv_shift_v"].append(shift_end)
            r["margin_v"].append(margin)
            r["const"].append(1.0 if const else 0.0)
            r["cc_err_v"].append(v_end - float(volt[end]) if const else math.nan)
            r["cc_pred_min_v"].append(min(v_start, v_end) if const else math.nan)
            r["cc_margin_v"].append(margin if const else math.nan)
    out = RecordWindows(rec.source.name, rec.nominal_temperature_c, rec.sha256, rec.dataset)
    for h in horizons:
        out.horizons[h] = {f: np.asarray(v, dtype=float) for f, v in rows[h].items()}
    return out


def _r(x: float, digits: int = 2) -> float | None:
    return round(float(x), digits) if math.isfinite(x) else None


def scores(w: dict[str, np.ndarray], k: float, low_soc: float) -> dict[str, Any]:
    """The figures of one horizon's windows: (a) at the top level, (b) under constant_current."""

    def block(err: np.ndarray, pred_min: np.ndarray, margin: np.ndarray, sel: np.ndarray,
              ) -> dict[str, Any]:
        e = err[sel]
        low = e[w["soc_ref"][sel] < low_soc]
        m = margin[sel]
        n = int(e.size)
        return {
            "rmse_mv": _r(1e3 * math.sqrt(float(np.mean(e * e)))) if n else None,
            "p99_abs_mv": _r(1e3 * float(np.quantile(np.abs(e), 0.99))) if n else None,
            "low_soc_p99_abs_mv": (
                _r(1e3 * float(np.quantile(np.abs(low), 0.99))) if low.size else None
            ),
            "optimistic_window_pct": (
                _r(100.0 * float(np.mean(pred_min[sel] - w["meas_min_v"][sel] > m)), 3)
                if n else None
            ),
            # measured ≥ predicted − margin  ⇔  model − measured ≤ margin
            "coverage_pct": _r(100.0 * float(np.mean(e <= m)), 3) if n else None,
            "nominal_coverage_pct": _r(nominal_coverage_pct(k), 3),
            "n_windows": n,
        }

    all_sel = np.ones(w["err_v"].size, dtype=bool)
    out = block(w["err_v"], w["pred_min_v"], w["margin_v"], all_sel)
    lim = w["discharge_limit_a"]
    out["discharge_limit_a"] = {
        "median": _r(float(np.median(lim))) if lim.size else None,
        "p5": _r(float(np.quantile(lim, 0.05))) if lim.size else None,
    }
    out["constant_current"] = block(
        w["cc_err_v"], w["cc_pred_min_v"], w["cc_margin_v"], w["const"] > 0.5
    )
    return out


def pooled(windows: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate the window arrays of several records (one horizon)."""
    return {f: np.concatenate([w[f] for w in windows]) for f in FIELDS}
