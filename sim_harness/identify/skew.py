"""Current-to-voltage sampling skew of the tester, identified from the HPPC pulse edges.

The pulse fits (:mod:`sim_harness.identify.hppc`) leave out the first loaded and the first
unloaded sample of every pulse. With each accepted pulse's own fitted parameters, those edge
samples are then predicted by the same model with the logged current delayed by δ,
i(t − δ) (linear in time, :func:`sim_harness.datasets.measurement.delayed_current`), and δ is
the one value for the whole tester that minimises the edge residuals (divided by the pulse
current, so every pulse weighs the same in ohms) — ``least_squares(method="trf")`` with bounds of
± one 0.1 s sample period. Only HPPC records enter; δ is then a measurement-chain parameter of
that tester's records (see :mod:`sim_harness.datasets.measurement`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.tables import Table2D
from sim_harness.datasets.loaders import CellRecord
from sim_harness.datasets.measurement import delayed_current
from sim_harness.identify import hppc

#: Bounds of the fitted delay [s] (one sample period of the 0.1 s pulse logging each way).
DELAY_BOUNDS_S = (-0.1, 0.1)


@dataclass(frozen=True)
class EdgeWindow:
    """One pulse window with its fitted parameters and the indices of its two edge samples."""

    window: Any  # hppc._Window
    params: tuple[float, ...]
    edges: tuple[int, ...]
    current_a: float
    temperature_c: float
    ocv_table: Table2D  # the record's one-column OCV (the one the pulse fits used)
    capacity_ah: float


@dataclass(frozen=True)
class DelayFit:
    """Fitted current delay and the edge residuals without and with it."""

    current_delay_s: float
    edge_rmse_mohm_before: float
    edge_rmse_mohm_after: float
    n_edges: int
    per_temperature_s: dict[float, float]

    def to_provenance(self, dataset: str) -> dict[str, Any]:
        """The ``provenance.measurement_chain`` entry of a parameter file."""
        return {
            "dataset": dataset,
            "current_delay_s": round(self.current_delay_s, 5),
            "method": (
                "current-to-voltage sampling skew of the tester: the logged current delayed by "
                "current_delay_s, i(t - delay), linear in time; fitted by least_squares(trf) to "
                "the first loaded and first unloaded sample of every accepted HPPC pulse, each "
                "predicted with that pulse's own fitted parameters (those samples are left out "
                "of the pulse fits); applied to this data set's records only"
            ),
            "edge_residual_rmse_mohm": {
                "without_delay": round(self.edge_rmse_mohm_before, 3),
                "with_delay": round(self.edge_rmse_mohm_after, 3),
            },
            "n_edge_samples": self.n_edges,
            "per_temperature_s": {
                f"{t:g}": round(d, 5) for t, d in sorted(self.per_temperature_s.items())
            },
        }


def edge_windows(
    record: CellRecord,
    sets: Sequence[hppc.PulseSet],
    fits: Sequence[hppc.PulseFit],
    ocv_table: Table2D,
    capacity_ah: float,
) -> list[EdgeWindow]:
    """The accepted pulses of one HPPC record with their own fitted parameters."""
    by_start = {p.start: p for s in sets for p in s.pulses}
    out = []
    for f in fits:
        for start, x in f.pulse_params:
            p = by_start[start]
            w = hppc._window(record, p, ocv_table, capacity_ah)
            edges = tuple(
                k - p.window_start for k in (p.start, p.stop) if 0 <= k - p.window_start < w.t.size
            )
            out.append(
                EdgeWindow(
                    w,
                    x,
                    edges,
                    p.current_a,
                    float(ocv_table.temp_grid_c[0]),
                    ocv_table,
                    capacity_ah,
                )
            )
    return out


def _edge_residuals(windows: Sequence[EdgeWindow], n_rc: int, delay_s: float) -> np.ndarray:
    parts = []
    for ew in windows:
        w = ew.window
        x = np.asarray(ew.params)
        cell = hppc._constant_cell(ew.ocv_table, ew.capacity_ah, n_rc, x)
        i = delayed_current(w.t, w.i, delay_s)
        sim = simulate(cell, w.t, i, ew.temperature_c, w.soc0).voltage_v
        model = x[1 + 2 * n_rc] + (sim - w.ocv0)
        idx = list(ew.edges)
        parts.append((model[idx] - w.v[idx]) / ew.current_a)
    return np.concatenate(parts) if parts else np.zeros(0)


def fit_current_delay(windows_by_temperature: dict[float, list[EdgeWindow]], n_rc: int) -> DelayFit:
    """One delay δ [s] for all temperatures (and, for information, one per temperature)."""
    from scipy.optimize import least_squares

    all_windows = [w for ws in windows_by_temperature.values() for w in ws]
    if not any(w.edges for w in all_windows):
        raise ValueError("no pulse edge samples to fit the current delay on")

    def solve(windows: Sequence[EdgeWindow]) -> float:
        sol = least_squares(
            lambda d: _edge_residuals(windows, n_rc, float(d[0])),
            [0.0],
            bounds=([DELAY_BOUNDS_S[0]], [DELAY_BOUNDS_S[1]]),
            method="trf",
            diff_step=[1e-3],
        )
        return float(sol.x[0])

    delay = solve(all_windows)
    per_t = {t: solve(ws) for t, ws in windows_by_temperature.items() if ws}
    before = _edge_residuals(all_windows, n_rc, 0.0)
    after = _edge_residuals(all_windows, n_rc, delay)

    def rms(r: np.ndarray) -> float:
        return float(math.sqrt(np.mean(r**2))) * 1e3 if r.size else math.nan

    return DelayFit(
        current_delay_s=delay,
        edge_rmse_mohm_before=rms(before),
        edge_rmse_mohm_after=rms(after),
        n_edges=int(before.size),
        per_temperature_s=per_t,
    )
