"""Calibrate the model-error term σ_model(soc, T, H) of the limits' voltage margin.

Per temperature group (records of one nominal ambient), horizon and SoC band (of the EKF's SoC at
the window's start, what the controller sees), σ_model is the smallest value ≥ 0 for which the
share of windows with ``model − measured ≤ margin_v(ΔOCV, k, σ_model)`` reaches the nominal
coverage Φ(k) (``ΔOCV`` = that window's OCV shift over k SoC σ, so the SoC uncertainty, already in
the margin's other term, is not counted again), and the share of windows whose predicted minimum
exceeds the measured minimum by more than the margin (optimistic windows) is at most 1 − Φ(k):
the larger of the two values. A band with fewer than ``min_windows`` windows takes
the value of the nearest band that has enough (the larger of two equally near). The table's
temperature grid is the median cell temperature of each group.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from controller.battery.tables import Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.errors import DataError
from sim_harness.validate.limits import RecordWindows, nominal_coverage_pct, pooled

#: SoC band edges [fraction] of the calibrated tables (grid points at the band centres).
SOC_EDGES = (0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.0)


def model_sigma_for_coverage(
    err_v: np.ndarray, ocv_shift_v: np.ndarray, k: float, coverage: float
) -> float:
    """Smallest σ_model [V] ≥ 0 with ``mean(err ≤ sqrt(ocv_shift² + (k·σ)²)) ≥ coverage``."""
    if err_v.size == 0:
        raise ValueError("no windows")
    if k <= 0.0:
        raise ValueError("k must be > 0 to calibrate a margin")

    def covered(sigma: float) -> float:
        return float(np.mean(err_v <= np.sqrt(ocv_shift_v**2 + (k * sigma) ** 2)))

    if covered(0.0) >= coverage:
        return 0.0
    lo, hi = 0.0, float(np.max(np.abs(err_v))) / k + 1e-3
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if covered(mid) >= coverage:
            hi = mid
        else:
            lo = mid
    return hi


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


def calibrate(
    records: Sequence[RecordWindows],
    horizons_s: Sequence[float],
    k: float,
    min_windows: int = 200,
    provenance: dict[str, Any] | None = None,
) -> tuple[ModelErrorTerm, list[dict[str, Any]]]:
    """The calibrated term and, per group/horizon/band, what it was fitted on (for the report)."""
    target = nominal_coverage_pct(k) / 100.0
    groups = sorted({r.temperature_c for r in records})
    centres = [0.5 * (a + b) for a, b in itertools.pairwise(SOC_EDGES)]
    temps: list[float] = []
    tables = []
    rows: list[dict[str, Any]] = []
    columns: dict[float, list[list[float]]] = {h: [] for h in horizons_s}
    for g in groups:
        members = [r for r in records if r.temperature_c == g]
        t_med: float | None = None
        for h in horizons_s:
            w = pooled([r.horizons[h] for r in members])
            if t_med is None:
                t_med = round(float(np.median(w["temp_c"])), 1) if w["temp_c"].size else g
            band_values: list[float | None] = []
            for lo, hi in itertools.pairwise(SOC_EDGES):
                sel = (w["soc_est"] >= lo) & (w["soc_est"] < hi if hi < 1.0 else True)
                n = int(np.count_nonzero(sel))
                value = None
                if n >= min_windows:
                    shift = w["ocv_shift_v"][sel]
                    value = max(
                        model_sigma_for_coverage(w["err_v"][sel], shift, k, target),
                        model_sigma_for_coverage(
                            w["pred_min_v"][sel] - w["meas_min_v"][sel], shift, k, target
                        ),
                    )
                band_values.append(value)
                rows.append({"temperature_c": g, "horizon_s": h, "soc_band": [lo, hi],
                             "n_windows": n,
                             "model_error_mv": None if value is None else round(value * 1e3, 2)})
            columns[h].append(_fill(band_values))
        assert t_med is not None
        temps.append(t_med)
    order = np.argsort(temps)
    temp_grid = [temps[j] for j in order]
    if len(set(temp_grid)) != len(temp_grid):
        raise DataError(f"two temperature groups share a median cell temperature: {temp_grid}")
    for h in horizons_s:
        values = [[columns[h][j][b] for j in order] for b in range(len(centres))]
        tables.append(Table2D(centres, temp_grid, values))
    prov = {
        "method": (
            "validate limits --calibrate-out: per temperature group, horizon and SoC band the "
            f"smallest model error s.t. the share of windows with model - measured <= "
            f"sqrt(dOCV(k*sigma_soc)^2 + (k*s)^2) at the window's end, and with predicted - "
            f"measured window minimum <= the same margin, both reach Phi(k) = {target:.4f} "
            f"(k = {k:g}); "
            f"bands with fewer than {min_windows} windows take the nearest band's value"
        ),
        "k": k,
        "nominal_coverage_pct": round(100.0 * target, 3),
        "soc_band_edges": list(SOC_EDGES),
        **(provenance or {}),
    }
    return ModelErrorTerm("calibrated", tuple(horizons_s), tuple(tables), prov), rows
