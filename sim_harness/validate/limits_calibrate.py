"""Calibrate the model-error term σ_model(soc, T, H, i) = a + b·|i| of the limits' voltage margin.

Per window the *required* σ is the smallest σ_model ≥ 0 that covers it: ``model − measured ≤
margin_v(ΔOCV, k, σ)`` (at the window's end) and, separately, ``predicted minimum − measured
minimum ≤ margin_v(ΔOCV, k, σ)`` (the optimistic-window criterion). ``ΔOCV`` is that window's OCV
shift over k SoC σ, so the SoC uncertainty, already the margin's other term, is not counted again.

Per temperature group (records of one nominal ambient) and horizon:

* **b** [Ω] (one value per group and horizon, the resistance error × current) is the value of a
  fixed grid that minimises the quantile-regression (pinball) loss of a + b·|i| against the
  required σ over the group's windows (|i|: the window's |mean current|), where for each b every
  SoC band's **a** [V] is the smallest value meeting the bound below (the loss's level: the
  band's covered share), so the margin follows the error's quantile at every current.
* **a** per SoC band (of the EKF's SoC at the window's start): the exceedances allowed are those
  whose share has a one-sided Wilson upper confidence bound (``confidence``) at most 1 − Φ(k),
  computed with the **effective** sample size n / τ, not n: windows start every tick and overlap,
  so neighbours share their error. τ is the integrated autocorrelation time of the exceedance
  indicator (per record in time order, Sokal's window with c = 5), at least H / (the windows'
  start spacing), the overlap alone. A band with little evidence gets a wide margin (with too
  little, every window is covered); one with fewer than ``min_windows`` windows takes the value
  of the nearest band that has enough (the larger of two equally near).

The table's temperature grid is the median cell temperature of each group.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from controller.battery.tables import Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.errors import DataError
from sim_harness.validate.limits import RecordWindows, nominal_coverage_pct

#: SoC band edges [fraction] of the calibrated tables (grid points at the band centres).
SOC_EDGES = (0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.0)
#: One-sided confidence of the upper bound on a band's share of uncovered windows.
CONFIDENCE = 0.90
#: Candidate resistance errors b [Ω, cell level] (0 and a log grid from 10 µΩ to 0.2 Ω).
B_GRID_OHM = (0.0, *(float(x) for x in np.geomspace(1e-5, 0.2, 60)))
#: Sokal's window constant for the integrated autocorrelation time.
_SOKAL_C = 5.0


def required_sigma(err_v: np.ndarray, ocv_shift_v: np.ndarray, k: float) -> np.ndarray:
    """Per window the smallest σ_model [V] ≥ 0 with ``err ≤ sqrt(ocv_shift² + (k·σ)²)``."""
    if k <= 0.0:
        raise ValueError("k must be > 0 to calibrate a margin")
    shift = np.abs(ocv_shift_v)
    gap = np.maximum(err_v * err_v - shift * shift, 0.0)
    return np.where(err_v > shift, np.sqrt(gap) / k, 0.0)


def model_sigma_for_coverage(
    err_v: np.ndarray, ocv_shift_v: np.ndarray, k: float, coverage: float
) -> float:
    """Smallest σ_model [V] ≥ 0 with ``mean(err ≤ sqrt(ocv_shift² + (k·σ)²)) ≥ coverage``."""
    if err_v.size == 0:
        raise ValueError("no windows")
    need = np.sort(required_sigma(err_v, ocv_shift_v, k))
    m = max(1, math.ceil(coverage * need.size - 1e-9))
    return float(need[m - 1])


def wilson_upper(share: float, n_eff: float, confidence: float = CONFIDENCE) -> float:
    """One-sided Wilson upper confidence bound on a proportion observed as ``share`` of
    ``n_eff`` (effective) trials."""
    z = _z(confidence)
    z2n = z * z / n_eff
    centre = share + 0.5 * z2n
    spread = z * math.sqrt(share * (1.0 - share) / n_eff + 0.25 * z2n / n_eff)
    return min(1.0, (centre + spread) / (1.0 + z2n))


def _z(confidence: float) -> float:
    """The standard normal quantile of ``confidence`` (bisection on erf; no scipy needed)."""
    lo, hi = -10.0, 10.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if 0.5 * (1.0 + math.erf(mid / math.sqrt(2.0))) < confidence:
            lo = mid
        else:
            hi = mid
    return hi


def allowed_share(n_eff: float, alpha: float, confidence: float = CONFIDENCE) -> float:
    """Largest observed share of uncovered windows whose Wilson upper bound (``n_eff``
    effective windows) is at most ``alpha``; 0 when even none uncovered is not enough evidence."""
    if n_eff <= 0.0 or wilson_upper(0.0, n_eff, confidence) > alpha:
        return 0.0
    lo, hi = 0.0, alpha
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if wilson_upper(mid, n_eff, confidence) <= alpha:
            lo = mid
        else:
            hi = mid
    return lo


def autocorrelation_time(segments: Sequence[np.ndarray], floor: float = 1.0) -> float:
    """Integrated autocorrelation time [windows] of a series given as independent segments
    (one per record, in time order): 1 + 2·Σρ up to Sokal's window, at least ``floor``."""
    parts = [np.asarray(s, dtype=float) for s in segments if len(s) > 1]
    if not parts:
        return floor
    x = np.concatenate(parts)
    mean, var = float(x.mean()), float(x.var())
    if var <= 0.0:
        return floor
    max_lag = max(len(p) for p in parts) - 1
    acov = np.zeros(max_lag + 1)
    pairs = np.zeros(max_lag + 1)
    for p in parts:
        d = p - mean
        n = d.size
        f = np.fft.rfft(d, 2 * n)
        ac = np.fft.irfft(f * np.conj(f), 2 * n)[:n]
        acov[:n] += ac
        pairs[:n] += np.arange(n, 0, -1)
    rho = acov[1:] / (pairs[1:] * var)
    tau = 1.0 + 2.0 * np.cumsum(rho)
    lags = np.arange(1, max_lag + 1)
    stop = np.nonzero(lags >= _SOKAL_C * tau)[0]
    value = float(tau[stop[0]] if stop.size else tau[-1])
    return max(value, floor)


def _upper_order(values: np.ndarray, n_allowed: int) -> float:
    """The smallest a ≥ 0 with at most ``n_allowed`` of ``values`` above it."""
    if n_allowed >= values.size:
        return 0.0
    top = np.partition(values, values.size - 1 - n_allowed)[values.size - 1 - n_allowed]
    return max(0.0, float(top))


class _Band:
    """One SoC band's windows of a group and horizon: the two required σ, |i|, the evidence."""

    def __init__(self, need: tuple[np.ndarray, np.ndarray], current_a: np.ndarray,
                 by_record: list[np.ndarray], floor: float, alpha: float) -> None:
        self.need = need
        self.current_a = current_a
        self.n = int(current_a.size)
        # τ of each criterion's exceedance indicator at its plain (b = 0, share alpha) quantile
        taus = []
        for req in need:
            level = _upper_order(req, int(alpha * self.n))
            taus.append(autocorrelation_time([req[j] > level for j in by_record], floor))
        self.tau = max(taus)
        self.n_eff = self.n / self.tau
        self.share = allowed_share(self.n_eff, alpha)
        self.n_allowed = math.floor(self.share * self.n + 1e-9)

    def a_for(self, b: float) -> float:
        """a [V] meeting the bound on both criteria with the resistance error ``b`` [Ω]."""
        return max(_upper_order(req - b * self.current_a, self.n_allowed) for req in self.need)

    def check_loss(self, b: float) -> float:
        """Quantile-regression (pinball) loss [V] of a + b·|i| at the band's covered share,
        summed over the windows and both criteria."""
        q = 1.0 - self.share
        fitted = self.a_for(b) + b * self.current_a
        total = 0.0
        for req in self.need:
            u = req - fitted
            total += float(np.sum(np.where(u >= 0.0, q * u, (q - 1.0) * u)))
        return total


def _fill(values: list[float | None]) -> list[float]:
    known = [j for j, v in enumerate(values) if v is not None]
    if not known:
        raise DataError("no SoC band has enough windows to calibrate")
    out = []
    for j, v in enumerate(values):
        if v is not None:
            out.append(v)
            continue
        d = min(abs(j - m) for m in known)
        out.append(max(values[m] or 0.0 for m in known if abs(j - m) == d))
    return out


def _start_spacing_s(members: Sequence[RecordWindows], h: float) -> float:
    """Median spacing [s] of consecutive window starts (the overlap's unit)."""
    gaps = np.concatenate([np.diff(r.horizons[h]["time_s"]) for r in members])
    gaps = gaps[gaps > 0.0]
    return float(np.median(gaps)) if gaps.size else h


def _calibrate_group(members: Sequence[RecordWindows], h: float, k: float, alpha: float,
                     min_windows: int) -> tuple[list[float | None], float, list[dict[str, Any]]]:
    """(a per SoC band or None, b, per-band report rows) of one temperature group and horizon."""
    floor = max(1.0, h / _start_spacing_s(members, h))
    bands: list[_Band | None] = []
    for lo, hi in itertools.pairwise(SOC_EDGES):
        need_err, need_min, cur, by_record = [], [], [], []
        offset = 0
        for r in members:
            w = r.horizons[h]
            sel = (w["soc_est"] >= lo) & (w["soc_est"] < hi if hi < 1.0 else True)
            shift = w["ocv_shift_v"][sel]
            need_err.append(required_sigma(w["err_v"][sel], shift, k))
            need_min.append(required_sigma(w["pred_min_v"][sel] - w["meas_min_v"][sel], shift, k))
            cur.append(w["current_a"][sel])
            n = int(np.count_nonzero(sel))
            by_record.append(np.arange(offset, offset + n))
            offset += n
        if offset < min_windows:
            bands.append(None)
            continue
        bands.append(_Band((np.concatenate(need_err), np.concatenate(need_min)),
                           np.concatenate(cur), by_record, floor, alpha))
    live = [band for band in bands if band is not None]
    if not live:
        raise DataError("no SoC band has enough windows to calibrate")
    best_b, best_cost = 0.0, math.inf
    for b in B_GRID_OHM:
        cost = sum(band.check_loss(b) for band in live)
        if cost < best_cost * (1.0 - 1e-9):
            best_b, best_cost = b, cost
    values: list[float | None] = [None if band is None else band.a_for(best_b) for band in bands]
    rows = []
    for (lo, hi), band, value in zip(itertools.pairwise(SOC_EDGES), bands, values, strict=True):
        rows.append({
            "horizon_s": h, "soc_band": [lo, hi], "n_windows": 0 if band is None else band.n,
            "n_effective": None if band is None else round(band.n_eff, 1),
            "allowed_uncovered_pct": None if band is None else round(100.0 * band.share, 3),
            "model_error_mv": None if value is None else round(value * 1e3, 2),
            "resistance_error_mohm": round(best_b * 1e3, 3),
        })
    return values, best_b, rows


def calibrate(
    records: Sequence[RecordWindows],
    horizons_s: Sequence[float],
    k: float,
    min_windows: int = 200,
    provenance: dict[str, Any] | None = None,
) -> tuple[ModelErrorTerm, list[dict[str, Any]]]:
    """The calibrated term and, per group/horizon/band, what it was fitted on (for the report)."""
    if k <= 0.0:
        raise ValueError("k must be > 0 to calibrate a margin")
    target = nominal_coverage_pct(k) / 100.0
    alpha = 1.0 - target
    groups = sorted({r.temperature_c for r in records})
    centres = [0.5 * (a + b) for a, b in itertools.pairwise(SOC_EDGES)]
    temps: list[float] = []
    rows: list[dict[str, Any]] = []
    a_columns: dict[float, list[list[float]]] = {h: [] for h in horizons_s}
    b_columns: dict[float, list[float]] = {h: [] for h in horizons_s}
    for g in groups:
        members = [r for r in records if r.temperature_c == g]
        t_all = np.concatenate([r.horizons[horizons_s[0]]["temp_c"] for r in members])
        temps.append(round(float(np.median(t_all)), 1) if t_all.size else g)
        for h in horizons_s:
            values, b, band_rows = _calibrate_group(members, h, k, alpha, min_windows)
            rows += [{"temperature_c": g, **row} for row in band_rows]
            a_columns[h].append(_fill(values))
            b_columns[h].append(b)
    order = np.argsort(temps)
    temp_grid = [temps[j] for j in order]
    if len(set(temp_grid)) != len(temp_grid):
        raise DataError(f"two temperature groups share a median cell temperature: {temp_grid}")
    a_tables, b_tables = [], []
    for h in horizons_s:
        a_tables.append(Table2D(centres, temp_grid,
                                [[a_columns[h][j][s] for j in order] for s in range(len(centres))]))
        b_tables.append(Table2D(centres, temp_grid,
                                [[b_columns[h][j] for j in order] for _ in centres]))
    prov = {
        "method": (
            "validate limits --calibrate-out: sigma_model = a + b*|i|. Per window the required "
            "sigma covers model - measured (window end) and predicted - measured window minimum "
            f"within sqrt(dOCV(k*sigma_soc)^2 + (k*sigma)^2) (k = {k:g}). Per temperature group "
            "and horizon, b (one value) is the grid value minimising the quantile-regression "
            "(pinball) loss of a + b*|i| against the required sigma; per SoC band, a is the "
            "smallest value whose share of uncovered windows has a one-sided "
            f"{CONFIDENCE:.0%} Wilson upper bound <= 1 - Phi(k) = {alpha:.4f} on the effective "
            "sample size n/tau (tau: integrated autocorrelation time of the exceedance "
            "indicator per record, Sokal window c = 5, at least the horizon over the window "
            f"spacing); bands with fewer than {min_windows} windows take the nearest band's value"
        ),
        "k": k,
        "nominal_coverage_pct": round(100.0 * target, 3),
        "confidence": CONFIDENCE,
        "soc_band_edges": list(SOC_EDGES),
        **(provenance or {}),
    }
    term = ModelErrorTerm("calibrated", tuple(horizons_s), tuple(a_tables), prov,
                          resistance_error_ohm=tuple(b_tables))
    return term, rows
