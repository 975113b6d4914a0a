"""A closed track from a curvature profile, and its speed profile under acceleration limits.

Segments (straights and constant-radius arcs) give the curvature κ(s) on a grid of step ds. The
limit speed is v_lat = sqrt(a_lat / |κ|) (capped at the top speed); a forward pass bounds it by the
traction limit and a backward pass by the braking limit, each inside the friction ellipse
(a_x / a_x,max)² + (v² κ / a_lat)² ≤ 1. Both passes run over three laps and the middle lap is kept,
so the profile is periodic (the start/finish line is no special point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_harness.sim.config import TrackSim

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Track:
    """Track on a uniform grid: ``s_m[i] = i·ds``; profiles are per grid point."""

    ds_m: float
    length_m: float
    curvature_per_m: FloatArray
    grade_sin: FloatArray
    speed_profile_mps: FloatArray
    x_m: FloatArray
    y_m: FloatArray

    @property
    def n(self) -> int:
        """Number of grid points."""
        return int(self.curvature_per_m.size)

    def lap_time_estimate_s(self) -> float:
        """Σ ds / v over the profile [s] (what a perfect driver needs per lap)."""
        return float(np.sum(self.ds_m / np.maximum(self.speed_profile_mps, 0.1)))


def _passes(v_lat: FloatArray, kappa: FloatArray, ds: float, a_x: float, a_b: float,
            a_lat: float) -> FloatArray:
    n = v_lat.size
    v = v_lat.copy()
    for i in range(1, n):  # traction
        lat = (v[i - 1] ** 2 * abs(kappa[i - 1]) / a_lat) ** 2
        ax = a_x * math.sqrt(max(0.0, 1.0 - min(lat, 1.0)))
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2.0 * ax * ds))
    for i in range(n - 2, -1, -1):  # braking
        lat = (v[i + 1] ** 2 * abs(kappa[i + 1]) / a_lat) ** 2
        ab = a_b * math.sqrt(max(0.0, 1.0 - min(lat, 1.0)))
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * ab * ds))
    return v


def build_track(cfg: TrackSim) -> Track:
    """Grid the segments and compute the speed profile (see the module docstring)."""
    ds = cfg.grid_step_m
    kappa_parts: list[FloatArray] = []
    grade_parts: list[FloatArray] = []
    for seg in cfg.segments:
        if seg.radius_m > 0.0:
            length = seg.radius_m * abs(math.radians(seg.angle_deg))
            k = math.copysign(1.0 / seg.radius_m, seg.angle_deg)
        else:
            length, k = seg.length_m, 0.0
        n = max(1, round(length / ds))
        g = seg.grade_pct / 100.0
        kappa_parts.append(np.full(n, k))
        grade_parts.append(np.full(n, g / math.sqrt(1.0 + g * g)))
    kappa = np.concatenate(kappa_parts)
    grade = np.concatenate(grade_parts)
    n = kappa.size
    with np.errstate(divide="ignore"):
        v_lat = np.where(kappa != 0.0, np.sqrt(cfg.lateral_accel_mps2 / np.abs(kappa)), np.inf)
    v_lat = np.minimum(v_lat, cfg.top_speed_mps)
    v3 = _passes(np.tile(v_lat, 3), np.tile(kappa, 3), ds, cfg.accel_mps2, cfg.brake_mps2,
                 cfg.lateral_accel_mps2)
    profile = v3[n:2 * n].copy()
    heading = np.cumsum(kappa * ds)
    x = np.cumsum(np.cos(heading) * ds)
    y = np.cumsum(np.sin(heading) * ds)
    return Track(ds_m=ds, length_m=n * ds, curvature_per_m=kappa, grade_sin=grade,
                 speed_profile_mps=profile, x_m=x, y_m=y)
