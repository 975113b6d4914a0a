"""Data-quality checks and the documented repair rule (Falai et al. 2022, §2.3), run on every trip
before any fit or score.

Detectors (thresholds are module constants):
- **gap**: a time step > 1.5 × the median step → the simulation restarts after it.
- **linear fill**: ≥ 5 s where speed, voltage and current are all exact straight lines (second
  differences within the logging resolution) and current is not constant → samples excluded, restart
  after the fill (TripB02 39.3–199.1 s).
- **spike**: speed jumping more than 1.5 m/s in one sample (15 m/s², not physical) → replaced by
  linear interpolation; aux-channel excursions lasting ≤ 1 s more than 500 W from the 5 s running
  median → replaced by the median.
- **stuck**: current or voltage frozen ≥ 10 s while moving → excluded; an aux channel frozen at a
  non-zero value in runs ≥ 60 s covering > 30 % of the trip → channel dropped; elevation frozen
  ≥ 60 s while moving → flagged.
- **linear elevation**: elevation a straight line within its 0.01 m resolution over a
  ``ELEV_LINEAR_WINDOW_S`` window (a fill between few map/GPS points: no local grade in it) →
  flagged. Flagged elevation samples (frozen or linear) take the accelerometer grade when the record
  has an accelerometer (``signals.py``), else keep the elevation grade (zero where frozen).
- **inconsistent aux**: at standstill (v < 0.1 m/s) the auxiliary power exceeds the battery power by
  > 300 W on > 10 % of the standstill time → the offending channel is dropped (heating first when
  the channels are separate, the stuck one if any; the whole aux signal in a generic CSV).
A dropped aux channel counts as zero load; the trip then relies on the base load of the model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sim_harness.vehicle.trip import FloatArray, Trip

GAP_FACTOR = 1.5
FILL_MIN_S = 5.0
FILL_D2_TOL = 0.0151  # logged with 2 decimals: a straight line's second difference is within ±0.01
SPEED_JUMP_MPS = 1.5
AUX_SPIKE_W = 500.0
AUX_SPIKE_MAX_S = 1.0
AUX_MEDIAN_S = 5.0
STUCK_ELECTRIC_S = 10.0
STUCK_AUX_S = 60.0
STUCK_AUX_FRACTION = 0.3
STUCK_ELEVATION_S = 60.0
ELEV_LINEAR_WINDOW_S = 30.0
ELEV_LINEAR_TOL_M = 0.016  # 0.01 m logging resolution: a straight line stays within ±0.01 m
MOVING_MPS = 2.0
STANDSTILL_MPS = 0.1
AUX_EXCESS_W = 300.0
AUX_INCONSISTENT_FRACTION = 0.1


@dataclass(frozen=True)
class Finding:
    """One data-quality finding: what, where [s], how many samples, and the action taken."""

    kind: str
    channel: str
    start_s: float
    end_s: float
    n_samples: int
    action: str

    def line(self) -> str:
        """One report line."""
        return (f"{self.kind:<16} {self.channel:<16} {self.start_s:8.1f}–{self.end_s:8.1f} s "
                f"{self.n_samples:6d} samples  → {self.action}")


@dataclass
class QualityReport:
    """All findings for one trip and the fraction of samples excluded."""

    file: str
    findings: list[Finding] = field(default_factory=list)
    excluded_fraction: float = 0.0

    def text(self) -> str:
        """Multi-line human report."""
        head = f"{Path(self.file).name}: {len(self.findings)} finding(s), "
        head += f"{100 * self.excluded_fraction:.1f} % samples excluded"
        return "\n".join([head] + ["  " + f.line() for f in self.findings])

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"file": self.file, "excluded_fraction": self.excluded_fraction,
                "findings": [f.__dict__ for f in self.findings]}


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of ``mask``."""
    if mask.size == 0:
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _equal_runs(x: FloatArray) -> list[tuple[int, int]]:
    """[start, end) runs of identical consecutive values (length ≥ 2)."""
    same = np.concatenate(([False], x[1:] == x[:-1]))
    out = []
    for s, e in _runs(same):
        out.append((s - 1, e))
    return out


def _running_median(x: FloatArray, n: int) -> FloatArray:
    from scipy.ndimage import median_filter

    return np.asarray(median_filter(x, size=max(1, n), mode="nearest"), dtype=float)


def _t(trip: Trip, i: int) -> float:
    return float(trip.time_s[min(i, trip.n - 1)])


def detect_gaps(trip: Trip) -> list[Finding]:
    """Time steps larger than ``GAP_FACTOR`` × the median step."""
    dt = np.diff(trip.time_s)
    nominal = float(np.median(dt))
    out = []
    for k in np.flatnonzero(dt > GAP_FACTOR * nominal).tolist():
        out.append(Finding("gap", "time", _t(trip, k), _t(trip, k + 1), 0, "restart after gap"))
    return out


def detect_linear_fills(trip: Trip) -> list[tuple[int, int]]:
    """[start, end) spans where speed, voltage and current are straight lines for ≥ FILL_MIN_S."""
    dt = float(np.median(np.diff(trip.time_s)))
    straight = np.ones(trip.n, dtype=bool)
    for x, scale in ((trip.speed_mps * 3.6, 1.0), (trip.voltage_v, 1.0), (trip.current_a, 1.0)):
        d2 = np.zeros(trip.n)
        d2[1:-1] = x[2:] - 2 * x[1:-1] + x[:-2]
        straight &= np.abs(d2) <= FILL_D2_TOL * scale
    moving_current = np.concatenate(([False], np.diff(trip.current_a) != 0))
    spans = []
    for s, e in _runs(straight):
        if (e - s) * dt >= FILL_MIN_S and moving_current[s:e].mean() > 0.9:
            spans.append((max(0, s - 1), min(trip.n, e + 1)))
    return spans


def detect_linear_elevation(trip: Trip, dt: float) -> NDArray[np.bool_]:
    """Samples in half-overlapping ``ELEV_LINEAR_WINDOW_S`` windows where the elevation changes but
    stays within ``ELEV_LINEAR_TOL_M`` of its least-squares line (a straight-line fill)."""
    n_win = max(10, round(ELEV_LINEAR_WINDOW_S / dt))
    out = np.zeros(trip.n, dtype=bool)
    if trip.n < n_win:
        return out
    x = np.arange(n_win, dtype=float)
    xc = x - x.mean()
    sxx = float(np.sum(xc * xc))
    h = trip.elevation_m
    for k in range(0, trip.n - n_win + 1, n_win // 2):
        seg = h[k:k + n_win]
        if seg.max() == seg.min():
            continue
        slope = float(np.sum(xc * (seg - seg.mean()))) / sxx
        line = seg.mean() + slope * xc
        if float(np.max(np.abs(seg - line))) <= ELEV_LINEAR_TOL_M:
            out[k:k + n_win] = True
    return out


def _aux_channels(trip: Trip) -> dict[str, FloatArray]:
    if trip.source_format == "bmw-i3":
        return {k: trip.channels[k] for k in ("heating_power_w", "aircon_power_w")
                if k in trip.channels}
    return {} if trip.aux_power_w is None else {"aux_power_w": trip.aux_power_w}


def check_and_repair(trip: Trip) -> QualityReport:
    """Run every detector on ``trip``, apply the repair rule in place and return the report."""
    report = QualityReport(file=trip.file)
    f = report.findings
    n = trip.n
    dt = float(np.median(np.diff(trip.time_s)))
    valid = np.ones(n, dtype=bool)
    restarts: set[int] = set()

    for g in detect_gaps(trip):
        f.append(g)
        restarts.add(int(np.searchsorted(trip.time_s, g.end_s)))

    for s, e in detect_linear_fills(trip):
        valid[s:e] = False
        restarts.add(min(e, n - 1))
        f.append(Finding("linear fill", "speed/V/I", _t(trip, s), _t(trip, e - 1), e - s,
                         "excluded, restart after"))

    # speed spikes (not at fill edges, which are already excluded)
    jump = np.abs(np.diff(trip.speed_mps)) > SPEED_JUMP_MPS
    jump_idx = [k for k in np.flatnonzero(jump).tolist() if valid[k] and valid[k + 1]]
    if jump_idx:
        bad = np.zeros(n, dtype=bool)
        for k in jump_idx:
            bad[k + 1] = True
        good = ~bad
        trip.speed_mps = np.interp(trip.time_s, trip.time_s[good], trip.speed_mps[good])
        for s, e in _runs(bad):
            f.append(Finding("spike", "speed", _t(trip, s), _t(trip, e - 1), e - s,
                             "interpolated"))

    moving = trip.speed_mps > MOVING_MPS
    for name, x in (("current", trip.current_a), ("voltage", trip.voltage_v)):
        for s, e in _equal_runs(x):
            if (e - s) * dt >= STUCK_ELECTRIC_S and moving[s:e].mean() > 0.5:
                valid[s:e] = False
                restarts.add(min(e, n - 1))
                f.append(Finding("stuck", name, _t(trip, s), _t(trip, e - 1), e - s,
                                 "excluded, restart after"))
    suspect = np.zeros(n, dtype=bool)
    where = ("accelerometer grade there" if trip.accel_mps2 is not None
             else "reported: grade 0 there")
    for s, e in _equal_runs(trip.elevation_m):
        if (e - s) * dt >= STUCK_ELEVATION_S and moving[s:e].mean() > 0.5:
            suspect[s:e] = True
            f.append(Finding("stuck", "elevation", _t(trip, s), _t(trip, e - 1), e - s, where))
    linear = detect_linear_elevation(trip, dt) & ~suspect
    if linear.any():
        spans = _runs(linear)
        f.append(Finding("linear fill", "elevation", _t(trip, spans[0][0]),
                         _t(trip, spans[-1][1] - 1), int(linear.sum()),
                         f"{len(spans)} straight-line span(s) ({100 * linear.mean():.0f} % of "
                         "trip): " + ("accelerometer grade there" if trip.accel_mps2 is not None
                                      else "grade from the line")))
    trip.elevation_suspect = suspect | linear

    _repair_aux(trip, report, dt)
    trip.valid = valid
    trip.restarts = sorted(restarts)
    report.excluded_fraction = float(1.0 - valid.mean())
    return report


def _repair_aux(trip: Trip, report: QualityReport, dt: float) -> None:
    """Spikes, stuck runs and standstill inconsistency of the auxiliary-power channels."""
    channels = _aux_channels(trip)
    if not channels:
        return
    f = report.findings
    win = round(AUX_MEDIAN_S / dt) | 1
    max_spike = round(AUX_SPIKE_MAX_S / dt)
    stuck_fraction: dict[str, float] = {}
    for name, x in channels.items():
        med = _running_median(x, win)
        dev = np.abs(x - med) > AUX_SPIKE_W
        fixed = x.copy()
        spikes = [(s, e) for s, e in _runs(dev) if e - s <= max_spike]
        for s, e in spikes:
            fixed[s:e] = med[s:e]
        if spikes:
            f.append(Finding("spike", name, _t(trip, spikes[0][0]), _t(trip, spikes[-1][1] - 1),
                             sum(e - s for s, e in spikes),
                             f"{len(spikes)} glitch(es) ≤ 1 s replaced by 5 s running median"))
        channels[name] = fixed
        stuck = 0
        for s, e in _equal_runs(fixed):
            if (e - s) * dt >= STUCK_AUX_S and abs(fixed[s]) > 1.0:
                stuck += e - s
        stuck_fraction[name] = stuck / trip.n
    drop: list[str] = [k for k, v in stuck_fraction.items() if v > STUCK_AUX_FRACTION]
    for name in drop:
        f.append(Finding("stuck", name, _t(trip, 0), _t(trip, trip.n - 1),
                         int(stuck_fraction[name] * trip.n),
                         f"channel dropped ({100 * stuck_fraction[name]:.0f} % of trip frozen)"))
    still = trip.speed_mps < STANDSTILL_MPS
    power = trip.battery_power_w
    for _ in range(len(channels)):
        total = sum((x for k, x in channels.items() if k not in drop), np.zeros(trip.n))
        excess = still & (total > power + AUX_EXCESS_W)
        if still.sum() == 0 or excess.sum() <= AUX_INCONSISTENT_FRACTION * still.sum():
            break
        left = [k for k in channels if k not in drop]
        if not left:
            break
        worst = max(left, key=lambda k: (stuck_fraction[k], k == "heating_power_w"))
        drop.append(worst)
        runs = _runs(excess)
        f.append(Finding("inconsistent", worst, _t(trip, runs[0][0]), _t(trip, runs[-1][1] - 1),
                         int(excess.sum()),
                         "aux above battery power at standstill: channel dropped"))
    for name in drop:
        channels[name] = np.zeros(trip.n)
    if trip.source_format == "bmw-i3":
        trip.channels.update(channels)
        trip.aux_power_w = sum(channels.values(), np.zeros(trip.n))
    else:
        trip.aux_power_w = channels["aux_power_w"]
