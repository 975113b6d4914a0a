"""One definition of an endurance's race window and of its average battery power and speed, used
by the simulator's summary (``powerctl sim endurance``, ``make demo``) and by ``powerctl margin``.

Race window: the race laps (the system-check lap(s) before them and anything after the finish
left out) without the standstills of at least ``STOP_MIN_S`` (start hold, driver change: FSAE
scores the driver change separately). Over the samples in it, each holding ``dt`` (forward
difference of time; the last sample the median step):

    race time T = Σ dt,   average battery power = Σ V·I·dt / T,   average speed = Σ v·dt / T
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Speed under which the car counts as standing [m/s].
STOP_MPS = 0.1
#: Standstills at least this long [s] are not race time (start hold, driver change).
STOP_MIN_S = 5.0
#: The definition in words, printed beside the figures.
RACE_WINDOW_TEXT = (f"over the race laps, driver change and standstills ≥ {STOP_MIN_S:g} s "
                    "excluded")


def sample_dt_s(time_s: FloatArray) -> FloatArray:
    """Duration each sample holds [s] (forward difference, last = median step)."""
    d = np.diff(time_s)
    return np.concatenate((d, [float(np.median(d)) if d.size else 0.0]))


def long_stops(time_s: FloatArray, speed_mps: FloatArray) -> BoolArray:
    """Samples inside standstills lasting at least ``STOP_MIN_S``."""
    still = speed_mps < STOP_MPS
    out = np.zeros(still.size, dtype=bool)
    d = np.diff(np.concatenate(([0], still.astype(np.int8), [0])))
    for s, e in zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True):
        if float(time_s[min(e, time_s.size - 1)] - time_s[s]) >= STOP_MIN_S:
            out[s:e] = True
    return out


def race_mask(time_s: FloatArray, speed_mps: FloatArray, lap: FloatArray, check_laps: int,
              race_laps: int | None) -> BoolArray:
    """The race window of a simulator record: laps ``check_laps`` … ``check_laps + race_laps −
    1`` (``lap`` = laps completed at each sample; ``race_laps`` None: to the end), long
    standstills excluded."""
    in_race = lap >= check_laps
    if race_laps is not None:
        in_race &= lap < check_laps + race_laps
    return np.asarray(in_race & ~long_stops(time_s, speed_mps))


@dataclass(frozen=True)
class RaceAverages:
    """Race time [s], distance [m] and averages over the race window."""

    race_time_s: float
    distance_m: float
    battery_power_kw: float
    speed_kmh: float


def race_averages(time_s: FloatArray, speed_mps: FloatArray, battery_power_w: FloatArray,
                  in_race: BoolArray) -> RaceAverages:
    """The averages of the module docstring (zeros for an empty window)."""
    dt = sample_dt_s(time_s)[in_race]
    t = float(np.sum(dt))
    if not t > 0.0:
        return RaceAverages(0.0, 0.0, 0.0, 0.0)
    dist = float(np.sum(speed_mps[in_race] * dt))
    energy_j = float(np.sum(battery_power_w[in_race] * dt))
    return RaceAverages(t, dist, energy_j / t / 1000.0, dist / t * 3.6)
