"""The one loader of trip records for every command that reads them (``fit vehicle``,
``validate vehicle``, ``diagnose vehicle``, the pack-ECM check): read (``trip.load_trip``: BMW i3
CSV or generic CSV), unit-check, run the data-quality checks and repair
(:mod:`sim_harness.vehicle.quality`), refuse a trip the checks leave unusable, derive the signals.

Unit checks (one-line ``DataError``): |V · I| above ``MAX_BATTERY_POWER_W`` (current in mA?),
speed above ``MAX_SPEED_MPS`` (km/h given?). A trip with fewer than ``MIN_USABLE_SAMPLES`` samples
left after the data-quality exclusions is refused with the findings that excluded them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.errors import DataError
from sim_harness.vehicle.quality import QualityReport, check_and_repair
from sim_harness.vehicle.signals import TripSignals, trip_signals
from sim_harness.vehicle.trip import Trip, load_trip

#: Largest plausible |battery power| of a road vehicle [W].
MAX_BATTERY_POWER_W = 2.0e6
#: Largest plausible speed [m/s] (360 km/h).
MAX_SPEED_MPS = 100.0
#: Fewest samples a trip must keep after the data-quality exclusions to be fitted or scored.
MIN_USABLE_SAMPLES = 10


def check_trip_units(trip: Trip) -> None:
    """DataError (one line) when current or speed are obviously in the wrong unit."""
    p_max = float(np.max(np.abs(trip.voltage_v * trip.current_a)))
    if p_max > MAX_BATTERY_POWER_W:
        raise DataError(f"trip file {trip.file}: |voltage_v · current_a| reaches {p_max / 1e3:.0f} "
                        "kW — current in mA? expected A (discharge positive)")
    v_max = float(np.max(trip.speed_mps))
    if v_max > MAX_SPEED_MPS:
        raise DataError(f"trip file {trip.file}: speed_mps reaches {v_max:g}, expected m/s "
                        "(km/h given?)")


def check_usable(trip: Trip, report: QualityReport) -> None:
    """DataError (one line) when the data-quality exclusions leave too few samples."""
    usable = int(trip.valid_mask().sum())
    if usable >= MIN_USABLE_SAMPLES:
        return
    causes = sorted({f"{f.kind} {f.channel}" for f in report.findings
                     if f.action.startswith("excluded")})
    why = f" ({', '.join(causes)})" if causes else ""
    raise DataError(f"trip file {trip.file}: {usable} of {trip.n} samples usable after the "
                    f"data-quality checks{why}, expected at least {MIN_USABLE_SAMPLES}")


def load_checked_trip(path: str | Path, use_accelerometer: bool = True
                      ) -> tuple[Trip, TripSignals, QualityReport]:
    """Load, unit-check, quality-check/repair one trip and derive its signals
    (``use_accelerometer=False``: ignore a logged accelerometer, elevation grade only)."""
    trip = load_trip(path)
    check_trip_units(trip)
    if not use_accelerometer:
        trip.accel_mps2 = None
    report = check_and_repair(trip)
    check_usable(trip, report)
    return trip, trip_signals(trip), report
