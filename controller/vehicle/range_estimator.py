"""Runtime range estimator and energy manager: plain floats, O(1) per tick, no allocation — safe
for the 10 ms loop.

Energy per distance is a rolling average with exponential forgetting over distance (window
``window_m``), seeded with a prior so that the first metres are not divided by ~0. Usable energy is
(SoC − SoC_min) · pack energy. Remaining range = usable energy / energy per distance. The
sustainable power is the average battery power that reaches SoC_min exactly at the finish: usable
energy divided by the time still needed for the remaining race distance at the rolling average
speed.
"""

from __future__ import annotations

import math

from controller.errors import ConfigError

_J_PER_WH = 3600.0


class RangeEstimator:
    """Remaining range, laps and sustainable average power from pack power, speed and SoC.

    Parameters: ``lap_length_m`` [m]; ``race_distance_m`` [m] or ``None`` (no energy manager);
    ``window_m`` [m] distance over which energy per distance is averaged; ``prior_wh_per_km``
    [Wh/km] and ``prior_speed_mps`` [m/s] seed the averages (weight of one window).
    """

    __slots__ = (
        "_dist_acc_m",
        "_distance_m",
        "_energy_acc_j",
        "_lap_length_m",
        "_race_distance_m",
        "_time_acc_s",
        "_usable_wh",
        "_window_m",
    )

    def __init__(
        self,
        lap_length_m: float,
        race_distance_m: float | None = None,
        window_m: float = 2000.0,
        prior_wh_per_km: float = 100.0,
        prior_speed_mps: float = 12.0,
    ) -> None:
        for key, value in (("lap_length_m", lap_length_m), ("window_m", window_m),
                           ("prior_wh_per_km", prior_wh_per_km),
                           ("prior_speed_mps", prior_speed_mps)):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"range estimator: {key} = {value!r}, expected a positive number")
        if race_distance_m is not None and not (
            math.isfinite(race_distance_m) and race_distance_m > 0.0
        ):
            raise ConfigError(
                f"range estimator: race_distance_m = {race_distance_m!r}, expected > 0 or None"
            )
        self._lap_length_m = float(lap_length_m)
        self._race_distance_m = None if race_distance_m is None else float(race_distance_m)
        self._window_m = float(window_m)
        self._dist_acc_m = float(window_m)
        self._energy_acc_j = prior_wh_per_km * _J_PER_WH * window_m / 1000.0
        self._time_acc_s = window_m / prior_speed_mps
        self._distance_m = 0.0
        self._usable_wh = 0.0

    def update(
        self,
        dt_s: float,
        pack_power_w: float,
        speed_mps: float,
        soc_fraction: float,
        soc_min_fraction: float,
        pack_energy_wh: float,
    ) -> None:
        """One tick: ``pack_power_w`` [W, discharge +], ``speed_mps`` [m/s], SoC fractions 0..1,
        ``pack_energy_wh`` [Wh] the pack energy at 100 % SoC."""
        dd = speed_mps * dt_s if speed_mps > 0.0 else 0.0
        keep = 1.0 - dd / self._window_m
        if keep < 0.0:
            keep = 0.0
        self._energy_acc_j = self._energy_acc_j * keep + pack_power_w * dt_s
        self._dist_acc_m = self._dist_acc_m * keep + dd
        self._time_acc_s = self._time_acc_s * keep + dt_s
        self._distance_m += dd
        margin = soc_fraction - soc_min_fraction
        self._usable_wh = margin * pack_energy_wh if margin > 0.0 else 0.0

    @property
    def distance_m(self) -> float:
        """Distance driven since start [m]."""
        return self._distance_m

    @property
    def usable_energy_wh(self) -> float:
        """Energy left above SoC_min [Wh]."""
        return self._usable_wh

    @property
    def energy_per_distance_wh_per_km(self) -> float:
        """Rolling battery energy per distance [Wh/km] (may be ≤ 0 on a long descent)."""
        return self._energy_acc_j / _J_PER_WH / (self._dist_acc_m / 1000.0)

    @property
    def remaining_range_km(self) -> float:
        """Usable energy / energy per distance [km]; inf when the rolling consumption is ≤ 0."""
        e = self.energy_per_distance_wh_per_km
        return self._usable_wh / e if e > 0.0 else math.inf

    @property
    def remaining_laps(self) -> float:
        """Remaining range in laps of ``lap_length_m``."""
        return self.remaining_range_km * 1000.0 / self._lap_length_m

    @property
    def average_speed_mps(self) -> float:
        """Rolling average speed over the same window [m/s]."""
        return self._dist_acc_m / self._time_acc_s

    @property
    def remaining_race_distance_m(self) -> float:
        """Race distance still to drive [m] (nan without a race distance)."""
        if self._race_distance_m is None:
            return math.nan
        left = self._race_distance_m - self._distance_m
        return left if left > 0.0 else 0.0

    @property
    def sustainable_power_w(self) -> float:
        """Average battery power [W] that reaches SoC_min exactly at the finish.

        usable energy / (remaining race distance / rolling average speed); nan without a race
        distance, inf once the race distance is covered.
        """
        left_m = self.remaining_race_distance_m
        if math.isnan(left_m):
            return math.nan
        if left_m <= 0.0:
            return math.inf
        time_left_s = left_m / self.average_speed_mps
        return self._usable_wh * _J_PER_WH / time_left_s

    def set_race_distance_m(self, race_distance_m: float) -> None:
        """Change the race distance [m] (a remote command, applied at a tick boundary); the
        distance already driven is kept."""
        if not (math.isfinite(race_distance_m) and race_distance_m > 0.0):
            raise ConfigError(
                f"range estimator: race_distance_m = {race_distance_m!r}, expected > 0"
            )
        self._race_distance_m = float(race_distance_m)
