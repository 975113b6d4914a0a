"""Error metrics of a validation run: evaluation mask, voltage errors, SoC errors, convergence.

Conventions (stated in docs/battery.md):
* Evaluation mask: samples at the tester's lower voltage limit (V ≤ V_min + ``limit_margin_v``)
  and the ``limit_guard_s`` after each such sample are left out — there the tester holds the cell
  at its limit and regulates the current. The evaluation also ends at the start of the final hold:
  the first limit touch after which the record never again runs ``hold_gap_s`` without touching
  the limit before its last loaded sample (at 25/10 °C that is the 2.5 V cut-off that ends the
  cycle; below 0 °C the tester then holds the cell at 2.5 V until its Ah target).
* Max |voltage error| leaves out the samples next to a current step larger than ``step_a``
  between consecutive samples: current and voltage are not always sampled at the same instant,
  which gives single-sample spikes. RMSE and MAE use every sample of the mask.
* Convergence time: from the EKF start until |SoC error| stays below the threshold (2 points)
  for every later evaluated sample; None when the last evaluated sample is still outside.
  A start whose evaluated span after it is shorter than the recovery window (300 s) cannot show
  a recovery within that window: its convergence is "not evaluable" (``evaluated_span_s``).
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np


def limit_mask(
    time_s: np.ndarray,
    voltage_v: np.ndarray,
    voltage_min_v: float,
    limit_margin_v: float = 0.01,
    limit_guard_s: float = 30.0,
    current_a: np.ndarray | None = None,
    hold_gap_s: float = 300.0,
) -> np.ndarray:
    """True where a sample is evaluated: not at, or within ``limit_guard_s`` after, the limit,
    and (when ``current_a`` is given) before the final hold (see the module docstring)."""
    touch_t = time_s[voltage_v <= voltage_min_v + limit_margin_v]
    if touch_t.size == 0:
        return np.ones(time_s.size, dtype=bool)
    # Last touch at or before each sample: excluded when it is within the guard time.
    k = np.searchsorted(touch_t, time_s, side="right") - 1
    last = np.where(k >= 0, touch_t[np.maximum(k, 0)], -np.inf)
    mask = (time_s - last) > limit_guard_s
    if current_a is not None:
        loaded = np.flatnonzero(np.abs(current_a) > 0.05)
        t_last = float(time_s[loaded[-1]]) if loaded.size else float(time_s[-1])
        gaps = np.diff(np.append(touch_t, max(t_last, float(touch_t[-1]))))
        long_gap = np.flatnonzero(gaps >= hold_gap_s)
        start = int(long_gap[-1]) + 1 if long_gap.size else 0
        if start < touch_t.size:
            mask &= time_s < touch_t[start]
    return np.asarray(mask)


def step_mask(current_a: np.ndarray, step_a: float) -> np.ndarray:
    """True where neither neighbour differs from the sample by more than ``step_a``."""
    d = np.abs(np.diff(current_a)) > step_a
    near = np.zeros(current_a.size, dtype=bool)
    near[1:] |= d
    near[:-1] |= d
    return ~near


def voltage_errors(err_v: np.ndarray, mask: np.ndarray, spike_free: np.ndarray) -> dict[str, float]:
    """RMSE, MAE (masked samples) and max |error| (masked and spike-free samples), in mV."""
    e = err_v[mask]
    if e.size == 0:
        return {"rmse": math.nan, "mae": math.nan, "max": math.nan, "mean": math.nan}
    e_max = err_v[mask & spike_free]
    return {
        "rmse": float(np.sqrt(np.mean(e**2))) * 1e3,
        "mae": float(np.mean(np.abs(e))) * 1e3,
        "max": float(np.max(np.abs(e_max))) * 1e3 if e_max.size else math.nan,
        "max_raw": float(np.max(np.abs(e))) * 1e3,
        "mean": float(np.mean(e)) * 1e3,
    }


#: Reference-SoC bands (fractions, descending) of the per-band mean voltage error.
SOC_BAND_EDGES = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05, 0.0)


def mean_error_by_soc(
    err_v: np.ndarray,
    soc: np.ndarray,
    mask: np.ndarray,
    edges: tuple[float, ...] = SOC_BAND_EDGES,
    min_samples: int = 100,
) -> list[dict[str, float | int | None]]:
    """Mean voltage error (mV) of the masked samples in each reference-SoC band ``(lo, hi]``.

    A slow, SoC-dependent model bias shows here (and is what a mid-record EKF start follows);
    bands with fewer than ``min_samples`` masked samples give ``mean_mv`` None.
    """
    out: list[dict[str, float | int | None]] = []
    for hi, lo in pairwise(edges):
        m = mask & (soc <= hi) & (soc > lo)
        n = int(np.count_nonzero(m))
        mean = round(float(np.mean(err_v[m])) * 1e3, 2) if n >= min_samples else None
        out.append({"soc_lo": lo, "soc_hi": hi, "n": n, "mean_mv": mean})
    return out


def soc_errors(err: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """RMSE and max |error| of a SoC error (fraction) over ``mask``, in percentage points."""
    e = err[mask]
    if e.size == 0:
        return {"rmse": math.nan, "max": math.nan}
    return {"rmse": float(np.sqrt(np.mean(e**2))) * 100.0, "max": float(np.max(np.abs(e))) * 100.0}


def convergence_time(
    time_s: np.ndarray, err: np.ndarray, mask: np.ndarray, start: int, threshold: float = 0.02
) -> float | None:
    """Seconds from ``time_s[start]`` until |err| < threshold on every later masked sample."""
    idx = np.flatnonzero(mask[start:]) + start
    if idx.size == 0:
        return None
    outside = np.abs(err[idx]) >= threshold
    if outside[-1]:
        return None
    if not outside.any():
        return 0.0
    last_out = int(np.flatnonzero(outside)[-1])
    return float(time_s[idx[last_out + 1]] - time_s[start])


def evaluated_span_s(time_s: np.ndarray, mask: np.ndarray, start: int) -> float:
    """Seconds from ``time_s[start]`` to the last evaluated sample at or after it (0 if none)."""
    idx = np.flatnonzero(mask[start:])
    return float(time_s[start + int(idx[-1])] - time_s[start]) if idx.size else 0.0


def within_sigma_pct(err: np.ndarray, sigma: np.ndarray, mask: np.ndarray, k: float = 2.0,
                     ) -> float:
    """Share [%] of ``mask`` samples whose |error| ≤ k·σ (nan when ``mask`` is empty): how
    honest the filter's σ is (95 % for k = 2 when the errors are Gaussian with that σ)."""
    e, s = np.abs(err[mask]), sigma[mask]
    if e.size == 0:
        return math.nan
    return float(np.mean(e <= k * s)) * 100.0


def correlation_time_s(err: np.ndarray, mask: np.ndarray, dt_s: float) -> float:
    """Correlation time [s] of an error series over its masked span (first to last masked
    sample): half the integrated autocorrelation time (Sokal window), i.e. τ of the
    first-order Gauss–Markov process with the same integral, ∫ρ = τ (nan below 2 samples)."""
    from sim_harness.validate.limits_calibrate import autocorrelation_time

    idx = np.flatnonzero(mask)
    if idx.size < 2:
        return math.nan
    return 0.5 * autocorrelation_time([err[idx[0]:idx[-1] + 1]]) * dt_s
