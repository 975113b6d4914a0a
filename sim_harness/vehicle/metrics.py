"""Falai et al.'s (2022) metrics (eq. 22–25, Tables 12–14): speed RMSE, R², distance and energy
errors."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sim_harness.vehicle.trip import FloatArray


@dataclass(frozen=True)
class TripMetrics:
    """One row of Tables 12–14 (errors signed: model − measured, in % of measured)."""

    file: str
    speed_rmse_mps: float
    r2: float
    distance_measured_km: float
    distance_model_km: float
    distance_error_pct: float
    energy_error_pct: float

    def to_dict(self) -> dict[str, object]:
        """JSON row."""
        return asdict(self)


def speed_metrics(measured: FloatArray, model: FloatArray, mask: FloatArray) -> tuple[float, float]:
    """(RMSE [m/s], R²) over the samples where ``mask`` is true (eq. 22–23)."""
    m = mask > 0.5
    err = measured[m] - model[m]
    rmse = float(np.sqrt(np.mean(err**2)))
    ss_tot = float(np.sum((measured[m] - measured[m].mean()) ** 2))
    r2 = 1.0 - float(np.sum(err**2)) / ss_tot if ss_tot > 0 else float("nan")
    return rmse, r2


def distance_km(speed_mps: FloatArray, dt_s: FloatArray, mask: FloatArray) -> float:
    """Σ v_k T_s over the masked samples [km] (eq. 24)."""
    return float(np.sum(speed_mps * dt_s * (mask > 0.5)) / 1000.0)


def energy_kwh(power_w: FloatArray, dt_s: FloatArray, mask: FloatArray) -> float:
    """Σ V_k I_k T_s over the masked samples [kWh] (eq. 25)."""
    return float(np.sum(power_w * dt_s * (mask > 0.5)) / 3.6e6)


def pct_error(model: float, measured: float) -> float:
    """(model − measured) / measured in % (nan when measured is 0)."""
    return 100.0 * (model - measured) / measured if measured != 0 else float("nan")
