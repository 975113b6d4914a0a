"""Validation of a cell parameter set on measured records: open loop and EKF.

Per record:
* Reference SoC: coulomb count from the record's start (a full charge for the Panasonic drive
  cycles; for a CSV ``initial_soc`` or the OCV at its first, resting voltage) with the parameter
  file's capacity at the record's nominal temperature, or the record's own ``soc`` column.
* Measurement chain: when the parameter file carries the tester's current-to-voltage skew
  (``provenance.measurement_chain``, identified on the HPPC pulse edges) and the record belongs
  to that data set, the record's current is delayed by it before anything else (no sample is
  dropped); other records are used as logged.
* Open loop: ``controller.battery.ecm.simulate`` from the reference initial SoC, measured cell
  temperature as input.
* EKF (``controller.battery.ekf.SocEkf``): started at sample 0 and again mid-record (the first
  sample under load after the middle of the evaluated span), each with the SoC wrong by +20 and
  −20 points and zero RC voltages. SoC RMSE/max are taken from ``settle_s`` after the start to the
  end; convergence time from the mid-record start (see :mod:`sim_harness.validate.metrics`),
  "not evaluable" when the evaluated span after it is shorter than ``converge_window_s``; the
  error and σ at ``converge_window_s`` after each start and the slow branches' open-loop voltage
  at it (which the EKF starts at 0 V) say why a start converges late; the share of samples with
  |error| ≤ 2σ (after ``settle_s``, and within ``converge_window_s`` of the start) says whether
  the filter's σ is honest.
* With ``fit_start_state`` (a diagnostic): the open-loop start state fitted on the record
  itself (:mod:`sim_harness.validate.start_state`).
* The open-loop voltage error's correlation time (:func:`metrics.correlation_time_s`): what the
  EKF's model-error bias state's τ_b is measured from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.battery.ecm import SimulationResult, simulate
from controller.battery.ekf import EkfSettings, SocEkf, open_loop_branches
from controller.battery.params import CellParameters
from controller.errors import DataError
from sim_harness.datasets.loaders import CellRecord
from sim_harness.datasets.measurement import applies_to, apply_chain, chain_of
from sim_harness.validate import metrics
from sim_harness.validate.start_state import fit_start_state


@dataclass(frozen=True)
class ValidationOptions:
    """Protocol settings (defaults are the documented protocol)."""

    soc_offset: float = 0.20  # initial EKF SoC error (fraction), applied + and −
    settle_s: float = 120.0  # SoC errors counted from this long after each EKF start
    converge_threshold: float = 0.02  # |SoC error| for "converged" (fraction)
    # a start followed by a shorter evaluated span cannot show a recovery within this window:
    # its convergence is "not evaluable" rather than "never"
    converge_window_s: float = 300.0
    # diagnostic: start the EKF's open-loop (slow) branches at the open-loop model's value at
    # the start sample instead of 0 V (what a restart cannot know; shows how much of a late
    # convergence that unknown state explains)
    seed_slow_branches: bool = False
    # diagnostic: fit the open-loop start state (start SoC, slow branches' voltage) on the
    # record itself (``sim_harness.validate.start_state``): how much of its error that explains
    fit_start_state: bool = False
    load_current_a: float = 0.5  # "under load" for the mid-record start (|I| above this)
    limit_margin_v: float = 0.01
    limit_guard_s: float = 30.0
    hold_gap_s: float = 300.0  # the final hold starts after the last limit-free stretch this long
    step_c_rate: float = 1.0  # current steps above this × capacity mark spike samples
    # Records without a soc column: Panasonic .mat files start at full charge (1.0); a generic
    # CSV starts at ``initial_soc`` when given, else at the OCV inverted at its first voltage
    # (the record is taken to start at rest; an error if it starts under load).
    initial_soc: float | None = None
    run_ekf: bool = True
    # Apply the tester's measurement chain stored in the parameter file (provenance
    # .measurement_chain: current-to-voltage sampling skew) to records of that data set.
    measurement_chain: bool = True


@dataclass
class FileResult:
    """Figures of one record (see ``to_json`` for the stable JSON keys)."""

    file: str
    temperature_c: float
    n_samples: int
    evaluated_fraction: float
    voltage: dict[str, float]
    soc_open_loop_end_pct: float
    ekf: dict[str, Any] = field(default_factory=dict)
    nominal_voltage_v: float = math.nan
    current_delay_s: float = 0.0  # measurement-chain skew applied to the record's current
    error_by_soc: list[dict[str, Any]] = field(default_factory=list)  # mean error per SoC band
    converge_window_s: float = 300.0  # ValidationOptions.converge_window_s
    #: correlation time of the open-loop voltage error [s] (``metrics.correlation_time_s``)
    model_error_correlation_s: float = math.nan
    #: the start-state fits (``start_state.fit_start_state``), None when not asked for
    start_state: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The acceptance-check keys first, then extra figures."""
        plus = self.ekf.get("start_plus", {})
        mid_plus = self.ekf.get("mid_plus", {})
        out: dict[str, Any] = {
            "file": self.file,
            "temperature_c": self.temperature_c,
            "voltage_rmse_mv": _r(self.voltage["rmse"]),
            "voltage_mae_mv": _r(self.voltage["mae"]),
            "voltage_max_mv": _r(self.voltage["max"]),
            "soc_rmse_pct": _r(plus.get("rmse")),
            "soc_max_pct": _r(plus.get("max")),
            "convergence_s": _r(mid_plus.get("convergence_s")),
            "convergence_evaluable": (
                None if not mid_plus
                else bool(mid_plus["evaluated_span_s"] >= self.converge_window_s)),
        }
        out["extra"] = {
            "n_samples": self.n_samples,
            "evaluated_fraction": _r(self.evaluated_fraction, 4),
            "voltage_mean_error_mv": _r(self.voltage["mean"]),
            "voltage_max_raw_mv": _r(self.voltage.get("max_raw")),
            "voltage_mae_pct_nominal": _r(self.voltage["mae"] / 10.0 / self.nominal_voltage_v, 4),
            "voltage_rmse_pct_nominal": _r(self.voltage["rmse"] / 10.0 / self.nominal_voltage_v, 4),
            "current_delay_s": self.current_delay_s,
            "model_error_correlation_s": _r(self.model_error_correlation_s, 1),
            "voltage_mean_error_by_soc_mv": self.error_by_soc,
            "ekf": {k: {kk: _r(vv) for kk, vv in v.items()} for k, v in self.ekf.items()},
        }
        if self.start_state is not None:
            out["extra"]["start_state"] = {
                k: None if fit is None else {kk: _r(vv, 4 if kk == "soc0" else 2)
                                             for kk, vv in fit.items()}
                for k, fit in self.start_state.items()}
        return out


def _r(value: float | None, digits: int = 2) -> float | None:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return None
    return round(float(value), digits)


def initial_soc_of(params: CellParameters, record: CellRecord, initial_soc: float | None) -> float:
    """Start SoC of a record without a soc column (see ``ValidationOptions.initial_soc``)."""
    if initial_soc is not None:
        return initial_soc
    if record.source.suffix.lower() == ".mat":
        return 1.0
    q_ah = params.capacity_ah(record.nominal_temperature_c)
    if abs(float(record.current_a[0])) > 0.05 * q_ah:
        raise DataError(
            f"{record.source}: starts under load ({record.current_a[0]:g} A) and has no soc "
            "column: give --initial-soc"
        )
    temp = float(record.temperature_c[0])
    grid = params.ocv_v.soc_grid
    ocv = params.ocv_v.evaluate(grid, np.full(grid.size, temp))
    return float(np.interp(record.voltage_v[0], ocv, grid))


def reference_soc(
    params: CellParameters, record: CellRecord, initial_soc: float | None = None
) -> np.ndarray:
    """Reference SoC (fraction): the record's soc column, else a coulomb count from the start."""
    if record.soc is not None:
        return record.soc
    initial_soc = initial_soc_of(params, record, initial_soc)
    q_ah = params.capacity_ah(record.nominal_temperature_c)
    dt = np.diff(record.time_s, prepend=record.time_s[0])
    return np.asarray(initial_soc - np.cumsum(record.current_a * dt) / (3600.0 * q_ah))


def run_ekf(
    params: CellParameters,
    settings: EkfSettings,
    record: CellRecord,
    start: int,
    soc0: float,
    v_rc0: list[float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """EKF SoC estimate and its σ [fraction] for samples ``start..`` (nan before ``start``);
    ``v_rc0``: the RC voltages it starts with [V] (default 0 V)."""
    t = record.time_s.tolist()
    i = record.current_a.tolist()
    v = record.voltage_v.tolist()
    temp = record.temperature_c.tolist()
    out = np.full(len(t), np.nan)
    sigma = np.full(len(t), np.nan)
    try:
        ekf = SocEkf(params, settings, soc0)
    except ValueError as exc:
        raise DataError(f"{params.name}: the EKF cannot run this parameter set ({exc})") from None
    if v_rc0 is not None:
        ekf.x[1:] = [float(x) for x in v_rc0]
    step = ekf.step
    est = [0.0] * (len(t) - start)
    var = [0.0] * (len(t) - start)
    prev_t = t[start]
    for n in range(start, len(t)):
        step(i[n], v[n], temp[n], t[n] - prev_t)
        prev_t = t[n]
        est[n - start] = ekf.x[0]
        var[n - start] = ekf.soc_sigma
    out[start:] = est
    sigma[start:] = var
    return out, sigma


def mid_start_index(record: CellRecord, mask: np.ndarray, load_current_a: float) -> int:
    """First sample under load at or after the middle of the evaluated span."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return record.time_s.size // 2
    t_mid = 0.5 * (record.time_s[idx[0]] + record.time_s[idx[-1]])
    k0 = int(np.searchsorted(record.time_s, t_mid))
    loaded = np.flatnonzero(np.abs(record.current_a[k0:]) > load_current_a)
    return k0 + int(loaded[0]) if loaded.size else k0


@dataclass(frozen=True)
class OpenLoop:
    """The open-loop run of one record under the protocol: the record with the parameter
    file's measurement chain applied (``current_delay_s`` [s], 0 when it does not apply), the
    reference SoC [fraction], the evaluation (limit) mask and the simulation."""

    record: CellRecord
    current_delay_s: float
    soc_ref: np.ndarray
    mask: np.ndarray
    sim: SimulationResult

    @property
    def error_v(self) -> np.ndarray:
        """Model − measured terminal voltage [V] per sample."""
        return np.asarray(self.sim.voltage_v - self.record.voltage_v)


def open_loop(
    params: CellParameters, record: CellRecord, options: ValidationOptions | None = None
) -> OpenLoop:
    """Chain, reference SoC, mask and the model run open loop from the reference start SoC."""
    opt = options or ValidationOptions()
    chain = chain_of(params.provenance) if opt.measurement_chain else None
    delay_s = chain.current_delay_s if chain is not None and applies_to(chain, record) else 0.0
    record = apply_chain(record, chain)
    t = record.time_s
    soc_ref = reference_soc(params, record, opt.initial_soc)
    mask = metrics.limit_mask(
        t,
        record.voltage_v,
        params.voltage_min_v,
        opt.limit_margin_v,
        opt.limit_guard_s,
        record.current_a,
        opt.hold_gap_s,
    )
    sim = simulate(params, t, record.current_a, record.temperature_c, float(soc_ref[0]))
    return OpenLoop(record, delay_s, soc_ref, mask, sim)


def validate_record(
    params: CellParameters,
    record: CellRecord,
    settings: EkfSettings,
    options: ValidationOptions | None = None,
) -> FileResult:
    """Open-loop and EKF figures of one record."""
    opt = options or ValidationOptions()
    run = open_loop(params, record, opt)
    record, soc_ref, mask = run.record, run.soc_ref, run.mask
    t = record.time_s
    err_v = run.error_v
    step_a = opt.step_c_rate * params.capacity_ah(record.nominal_temperature_c)
    spike_free = metrics.step_mask(record.current_a, step_a)
    voltage = metrics.voltage_errors(err_v, mask, spike_free)
    nominal = params.nominal_voltage_v or 0.5 * (params.voltage_min_v + params.voltage_max_v)
    result = FileResult(
        file=record.source.name,
        temperature_c=record.nominal_temperature_c,
        n_samples=len(record),
        evaluated_fraction=float(mask.mean()),
        voltage=voltage,
        soc_open_loop_end_pct=float(run.sim.soc[-1] * 100.0),
        nominal_voltage_v=nominal,
        current_delay_s=run.current_delay_s,
        error_by_soc=metrics.mean_error_by_soc(err_v, soc_ref, mask),
        converge_window_s=opt.converge_window_s,
        model_error_correlation_s=metrics.correlation_time_s(
            err_v, mask, float(np.median(np.diff(t))) if t.size > 1 else math.nan),
    )
    slow = open_loop_branches(params, settings.slow_branch_tau_s)
    if opt.fit_start_state:
        result.start_state = fit_start_state(params, record, float(soc_ref[0]), mask, slow)
    if not opt.run_ekf:
        return result
    mid = mid_start_index(record, mask, opt.load_current_a)
    for label, start in (("start", 0), ("mid", mid)):
        # the open-loop branches' voltage the model has built up by ``start``: the EKF starts
        # them at 0 V (or, with ``seed_slow_branches``, at this value)
        v_slow = [float(run.sim.v_rc_v[k, start]) if s else 0.0 for k, s in enumerate(slow)]
        v_rc0 = v_slow if opt.seed_slow_branches and any(slow) else None
        for sign_label, sign in (("plus", 1.0), ("minus", -1.0)):
            est, sigma = run_ekf(
                params, settings, record, start, float(soc_ref[start]) + sign * opt.soc_offset,
                v_rc0,
            )
            err = est - soc_ref
            settled = mask & (t >= t[start] + opt.settle_s)
            settled[:start] = False
            figures: dict[str, Any] = dict(metrics.soc_errors(err, settled))
            figures["convergence_s"] = metrics.convergence_time(
                t, err, mask, start, opt.converge_threshold
            )
            figures["start_time_s"] = float(t[start] - t[0])
            figures["evaluated_span_s"] = metrics.evaluated_span_s(t, mask, start)
            at = min(int(np.searchsorted(t, t[start] + opt.converge_window_s)), t.size - 1)
            figures["error_at_window_pct"] = float(err[at]) * 100.0
            figures["sigma_at_window_pct"] = float(sigma[at]) * 100.0
            # is the σ honest? share of samples with |error| ≤ 2σ, after the settle time and
            # within the window after the start
            figures["within_2sigma_pct"] = metrics.within_sigma_pct(err, sigma, settled)
            window = mask & (t <= t[start] + opt.converge_window_s)
            window[:start] = False
            figures["within_2sigma_window_pct"] = metrics.within_sigma_pct(err, sigma, window)
            figures["slow_branch_v_at_start_mv"] = sum(v_slow) * 1e3
            result.ekf[f"{label}_{sign_label}"] = figures
    return result
