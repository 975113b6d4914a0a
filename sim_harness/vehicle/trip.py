"""Trip records: the BMW i3 CSV as published and the generic CSV, loaded into one form.

Inside a :class:`Trip` the battery current is discharge POSITIVE [A] (the BMW files log discharge
negative; converted here), speed in m/s, power in W.

Generic CSV (comma-separated, header row): ``time_s, speed_mps, voltage_v, current_a, elevation_m``
with discharge-positive current; optional ``aux_power_w`` (heating + air conditioning, W),
``ambient_temp_c`` (°C) and ``accel_mps2`` (longitudinal accelerometer, m/s², forward
positive, gravity included as a sensor reads it: a_x = dv/dt + g sin α; used for road grade where
the elevation channel is frozen or a straight-line fill, see ``signals.py``).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controller.cli_contract import atomic_output
from controller.errors import DataError

FloatArray = NDArray[np.float64]

GENERIC_REQUIRED = ("time_s", "speed_mps", "voltage_v", "current_a", "elevation_m")
GENERIC_OPTIONAL = ("aux_power_w", "ambient_temp_c", "accel_mps2")

#: BMW i3 column headers (as published) → our names; factor converts to SI / our sign convention.
BMW_COLUMNS: dict[str, tuple[str, float]] = {
    "Time [s]": ("time_s", 1.0),
    "Velocity [km/h]": ("speed_mps", 1.0 / 3.6),
    "Elevation [m]": ("elevation_m", 1.0),
    "Battery Voltage [V]": ("voltage_v", 1.0),
    "Battery Current [A]": ("current_a", -1.0),
    "Heating Power CAN [kW]": ("heating_power_w", 1000.0),
    "AirCon Power [kW]": ("aircon_power_w", 1000.0),
    "Ambient Temperature [°C]": ("ambient_temp_c", 1.0),
    "Battery Temperature [°C]": ("battery_temp_c", 1.0),
    "SoC [%]": ("soc_bms_pct", 1.0),
    "Motor Torque [Nm]": ("motor_torque_nm", 1.0),
    "Longitudinal Acceleration [m/s^2]": ("accel_mps2", 1.0),
}
BMW_REQUIRED = ("Time [s]", "Velocity [km/h]", "Elevation [m]", "Battery Voltage [V]",
                "Battery Current [A]")


@dataclass
class Trip:
    """One driving record on a uniform time base (arrays of equal length)."""

    file: str
    time_s: FloatArray
    speed_mps: FloatArray
    voltage_v: FloatArray
    current_a: FloatArray
    elevation_m: FloatArray
    aux_power_w: FloatArray | None = None
    ambient_temp_c: FloatArray | None = None
    #: longitudinal accelerometer [m/s²] (a_x = dv/dt + g sin α), when logged
    accel_mps2: FloatArray | None = None
    #: samples whose elevation is frozen or a straight-line fill (set by the data-quality check)
    elevation_suspect: NDArray[np.bool_] | None = None
    #: further channels by name (BMW: heating_power_w, aircon_power_w, battery_temp_c, soc_bms_pct…)
    channels: dict[str, FloatArray] = field(default_factory=dict)
    #: samples usable for fitting and scoring (set by the data-quality repair)
    valid: NDArray[np.bool_] | None = None
    #: indices where the record restarts after an excluded span (simulation re-initialises there)
    restarts: list[int] = field(default_factory=list)
    source_format: str = "generic"

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.time_s.size)

    @property
    def battery_power_w(self) -> FloatArray:
        """V · I [W], discharge positive."""
        return self.voltage_v * self.current_a

    @property
    def name(self) -> str:
        """File stem (e.g. ``TripA01``)."""
        return Path(self.file).stem

    def valid_mask(self) -> NDArray[np.bool_]:
        """The valid mask (all True before any repair)."""
        return np.ones(self.n, dtype=bool) if self.valid is None else self.valid


def _read_rows(path: Path, encoding: str, delimiter: str) -> tuple[list[str], list[list[str]]]:
    try:
        with path.open(encoding=encoding, newline="") as fh:
            reader = csv.reader(fh, delimiter=delimiter)
            header = next(reader, None)
            rows = [r for r in reader if r and any(c.strip() for c in r)]
    except OSError as exc:
        raise DataError(f"trip file {path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise DataError(f"trip file {path}: not {encoding} text") from None
    if header is None:
        raise DataError(f"trip file {path}: empty file, expected a header row")
    return [h.strip() for h in header], rows


def _column(path: Path, rows: list[list[str]], index: int, name: str) -> FloatArray:
    out = np.empty(len(rows))
    for k, row in enumerate(rows):
        try:
            cell = row[index].strip()
            out[k] = float(cell) if cell else np.nan
        except (IndexError, ValueError):
            value = row[index] if index < len(row) else "<missing>"
            raise DataError(
                f"trip file {path}: row {k + 2}, column {name!r} = {value!r}, expected a number"
            ) from None
    return out


def _check_time(path: Path, time_s: FloatArray) -> None:
    if time_s.size < 10:
        raise DataError(f"trip file {path}: {time_s.size} data rows, expected at least 10")
    if not np.all(np.isfinite(time_s)):
        raise DataError(f"trip file {path}: empty or non-numeric time value")
    if np.any(np.diff(time_s) <= 0):
        k = int(np.argmax(np.diff(time_s) <= 0))
        raise DataError(
            f"trip file {path}: time not increasing at row {k + 3} "
            f"({time_s[k]} → {time_s[k + 1]} s)"
        )


def _fill_nan(x: FloatArray) -> FloatArray:
    """Replace isolated empty cells by the previous value (first valid for leading ones)."""
    bad = ~np.isfinite(x)
    if not bad.any():
        return x
    if bad.all():
        return np.zeros_like(x)
    idx = np.where(~bad, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = x[idx]
    first = int(np.argmax(~bad))
    out[:first] = x[first]
    return out


def load_bmw_trip(path: str | Path) -> Trip:
    """Load a BMW i3 trip (``;``-separated, cp1252) as published; current made discharge +."""
    p = Path(path)
    header, rows = _read_rows(p, "cp1252", ";")
    index = {h: i for i, h in enumerate(header)}
    for col in BMW_REQUIRED:
        if col not in index:
            raise DataError(f"trip file {p}: missing column {col!r} (BMW i3 format)")
    data: dict[str, FloatArray] = {}
    for col, (name, factor) in BMW_COLUMNS.items():
        if col in index:
            data[name] = _fill_nan(_column(p, rows, index[col], col)) * factor
    _check_time(p, data["time_s"])
    aux: FloatArray | None = None
    if "heating_power_w" in data or "aircon_power_w" in data:
        zeros = np.zeros(data["time_s"].size)
        aux = data.get("heating_power_w", zeros) + data.get("aircon_power_w", zeros)
    channels = {k: v for k, v in data.items() if k not in (
        "time_s", "speed_mps", "voltage_v", "current_a", "elevation_m", "ambient_temp_c",
        "accel_mps2")}
    return Trip(
        file=str(p), time_s=data["time_s"], speed_mps=data["speed_mps"],
        voltage_v=data["voltage_v"], current_a=data["current_a"],
        elevation_m=data["elevation_m"], aux_power_w=aux,
        ambient_temp_c=data.get("ambient_temp_c"), accel_mps2=data.get("accel_mps2"),
        channels=channels, source_format="bmw-i3",
    )


def load_generic_trip(path: str | Path) -> Trip:
    """Load the generic CSV (see module docstring)."""
    p = Path(path)
    header, rows = _read_rows(p, "utf-8", ",")
    index = {h: i for i, h in enumerate(header)}
    for col in GENERIC_REQUIRED:
        if col not in index:
            raise DataError(
                f"trip file {p}: missing column {col!r}, expected columns "
                f"{', '.join(GENERIC_REQUIRED)} (optional {', '.join(GENERIC_OPTIONAL)})"
            )
    data = {c: _column(p, rows, index[c], c) for c in GENERIC_REQUIRED + GENERIC_OPTIONAL
            if c in index}
    _check_time(p, data["time_s"])
    for c in GENERIC_REQUIRED:
        if not np.all(np.isfinite(data[c])):
            k = int(np.argmax(~np.isfinite(data[c])))
            raise DataError(f"trip file {p}: row {k + 2}, column {c!r} is empty, expected a number")
    for c in GENERIC_OPTIONAL:
        if c in data:
            data[c] = _fill_nan(data[c])
    if np.any(data["speed_mps"] < -0.5):
        raise DataError(f"trip file {p}: negative speed_mps, expected speed ≥ 0 m/s")
    return Trip(
        file=str(p), time_s=data["time_s"], speed_mps=np.maximum(data["speed_mps"], 0.0),
        voltage_v=data["voltage_v"], current_a=data["current_a"],
        elevation_m=data["elevation_m"], aux_power_w=data.get("aux_power_w"),
        ambient_temp_c=data.get("ambient_temp_c"), accel_mps2=data.get("accel_mps2"),
        source_format="generic",
    )


def load_trip(path: str | Path) -> Trip:
    """Load either format, recognised by its header line."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            first = fh.readline()
    except OSError as exc:
        raise DataError(f"trip file {p}: cannot read ({exc.strerror})") from None
    text = first.decode("cp1252", errors="replace")
    if "Velocity [km/h]" in text or ";" in text:
        return load_bmw_trip(p)
    return load_generic_trip(p)


def write_generic_trip(trip: Trip, path: str | Path) -> None:
    """Write ``trip`` as generic CSV (with aux and ambient temperature where present)."""
    cols: list[tuple[str, FloatArray]] = [
        ("time_s", trip.time_s), ("speed_mps", trip.speed_mps), ("voltage_v", trip.voltage_v),
        ("current_a", trip.current_a), ("elevation_m", trip.elevation_m)]
    if trip.aux_power_w is not None:
        cols.append(("aux_power_w", trip.aux_power_w))
    if trip.ambient_temp_c is not None:
        cols.append(("ambient_temp_c", trip.ambient_temp_c))
    if trip.accel_mps2 is not None:
        cols.append(("accel_mps2", trip.accel_mps2))
    with atomic_output(path) as fh:
        w = csv.writer(fh)
        w.writerow([c for c, _ in cols])
        for k in range(trip.n):
            w.writerow([f"{arr[k]:.6g}" for _, arr in cols])
