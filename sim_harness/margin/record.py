"""Endurance records for the margin study, loaded into one form.

Accepted inputs:

- the directory written by ``powerctl sim endurance --out DIR`` (``DIR/signals.csv``, columns of
  ``sim_harness/sim/run.py: COLUMNS``; ``DIR/summary.json`` gives the number of check laps);
- the signal table of ``powerctl replay LOG --config F --signals S.csv``
  (``sim_harness/replay/signals.py``): ``time_s, soc_pct, hottest_node_c_<m>`` plus the model
  inputs ``pack_current_a, pack_voltage_v, phase_current_peak_a_<m>`` (or
  ``phase_current_rms_a_<m>``), ``coolant_temp_c_<m>, vehicle_speed_mps, cell_temp_max_c``; peak
  phase current becomes RMS with the motor file's conversion (I_rms = |I_pk| × factor, as the
  controller does).

Inside a record the pack current is discharge POSITIVE [A]; every array has one value per sample;
records finer than ``RESAMPLE_DT_S`` are block-averaged to it (RMS currents as √mean(I²)).

Race window (``sim_harness.race_window``, the definition the simulator's summary uses too): in a
simulator record the laps after the system-check lap(s) (``lap ≥ len(summary.check_lap_times_s)``
and before the finish crossing); in a replayed log the whole record. Standstills of at least
``STOP_MIN_S`` (start hold, driver change) are excluded from the race time, as FSAE scores the
driver change separately.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controller.errors import DataError, InputError
from sim_harness.race_window import long_stops, race_mask, sample_dt_s

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

RESAMPLE_DT_S = 0.1

SIM_COLUMNS = ("t_s", "speed_mps", "pack_current_a", "pack_voltage_v", "soc_pct", "coolant_c")
REPLAY_COLUMNS = ("time_s", "pack_current_a", "pack_voltage_v", "soc_pct", "vehicle_speed_mps")


@dataclass
class EnduranceRecord:
    """One endurance run on a uniform time base (SI units, discharge-positive current)."""

    source: str
    kind: str  # "sim" or "replay"
    time_s: FloatArray
    speed_mps: FloatArray
    pack_current_a: FloatArray
    pack_voltage_v: FloatArray
    #: (n_motors, N) RMS phase current [A] and coolant temperature at each motor [°C]
    motor_rms_a: FloatArray
    coolant_c: FloatArray
    cell_temp_c: FloatArray
    #: recorded SoC [%] (sim: truth pack mean; replay: the controller's estimate)
    soc_pct: FloatArray
    #: recorded hottest motor temperature per sample [°C] (sim: truth winding; replay: model)
    motor_temp_c: FloatArray
    #: samples inside the race window, moving or briefly stopped (long stops excluded)
    in_race: BoolArray
    motor_names: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.time_s.size)

    @property
    def dt_s(self) -> FloatArray:
        """Duration each sample holds [s] (forward difference, last = nominal step)."""
        return sample_dt_s(self.time_s)

    @property
    def pack_power_w(self) -> FloatArray:
        """V · I [W], discharge positive."""
        return self.pack_voltage_v * self.pack_current_a


def _read_csv(path: Path) -> tuple[list[str], FloatArray]:
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = [r for r in reader if r]
    except OSError as exc:
        raise InputError(f"endurance record {path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise DataError(f"endurance record {path}: not UTF-8 text, expected a CSV") from None
    if header is None or len(rows) < 10:
        raise DataError(f"endurance record {path}: {len(rows)} data rows, expected at least 10")
    header = [h.strip() for h in header]
    data = np.full((len(rows), len(header)), np.nan)
    for k, row in enumerate(rows):
        for j, cell in enumerate(row[: len(header)]):
            try:
                data[k, j] = float(cell)
            except ValueError:
                data[k, j] = np.nan  # text columns (reason names) are not used
    return header, data


def _col(path: Path, header: list[str], data: FloatArray, name: str) -> FloatArray:
    if name not in header:
        raise DataError(f"endurance record {path}: missing column {name!r}")
    x = data[:, header.index(name)]
    if not np.all(np.isfinite(x)):
        k = int(np.argmax(~np.isfinite(x)))
        raise DataError(f"endurance record {path}: row {k + 2}, column {name!r} is not a number")
    return np.asarray(x, dtype=float)


def _block(x: FloatArray, n: int, rms: bool = False) -> FloatArray:
    m = x.shape[-1] // n
    y = x[..., : m * n].reshape(*x.shape[:-1], m, n)
    return np.asarray(np.sqrt(np.mean(y * y, axis=-1)) if rms else np.mean(y, axis=-1))


def _resample(rec: EnduranceRecord) -> EnduranceRecord:
    dt = float(np.median(np.diff(rec.time_s)))
    n = round(RESAMPLE_DT_S / dt)
    if n <= 1:
        return rec
    return EnduranceRecord(
        source=rec.source, kind=rec.kind, time_s=rec.time_s[: (rec.n // n) * n: n].copy(),
        speed_mps=_block(rec.speed_mps, n), pack_current_a=_block(rec.pack_current_a, n),
        pack_voltage_v=_block(rec.pack_voltage_v, n),
        motor_rms_a=_block(rec.motor_rms_a, n, rms=True), coolant_c=_block(rec.coolant_c, n),
        cell_temp_c=_block(rec.cell_temp_c, n), soc_pct=_block(rec.soc_pct, n),
        motor_temp_c=_block(rec.motor_temp_c, n),
        in_race=_block(rec.in_race.astype(float), n) > 0.5, motor_names=rec.motor_names)


def _check_time(path: Path, t: FloatArray) -> None:
    if np.any(np.diff(t) <= 0.0):
        k = int(np.argmax(np.diff(t) <= 0.0))
        raise DataError(f"endurance record {path}: time not increasing at row {k + 3}")


def load_sim_record(directory: Path, motor_names: tuple[str, ...]) -> EnduranceRecord:
    """``powerctl sim endurance`` output directory."""
    path = directory / "signals.csv"
    if not path.is_file():
        raise InputError(f"--log {directory}: no signals.csv in it, expected the directory "
                         "written by `powerctl sim endurance --out DIR` or a replay signal CSV")
    header, data = _read_csv(path)
    cols = {c: _col(path, header, data, c) for c in SIM_COLUMNS}
    t = cols["t_s"]
    _check_time(path, t)
    names = tuple(m.lower() for m in motor_names)
    rms = np.vstack([_col(path, header, data, f"i_rms_{m}_a") for m in names])
    wind = np.vstack([_col(path, header, data, f"winding_{m}_c") for m in names])
    check_laps = 1
    race_laps: int | None = None
    summary = directory / "summary.json"
    if summary.is_file():
        try:
            s = json.loads(summary.read_text(encoding="utf-8"))
            check_laps = len(s.get("check_lap_times_s", [None]))
            race_laps = len(s["lap_times_s"]) if "lap_times_s" in s else None
        except (json.JSONDecodeError, TypeError) as exc:
            raise DataError(f"endurance record {summary}: not a summary JSON ({exc})") from None
    lap = _col(path, header, data, "lap")
    cell = (_col(path, header, data, "cell_temp_max_c") if "cell_temp_max_c" in header
            else np.full(t.size, 25.0))
    speed = cols["speed_mps"]
    rec = EnduranceRecord(
        source=str(directory), kind="sim", time_s=t, speed_mps=speed,
        pack_current_a=cols["pack_current_a"], pack_voltage_v=cols["pack_voltage_v"],
        motor_rms_a=rms, coolant_c=np.vstack([cols["coolant_c"]] * len(names)),
        cell_temp_c=cell, soc_pct=cols["soc_pct"], motor_temp_c=np.max(wind, axis=0),
        in_race=race_mask(t, speed, lap, check_laps, race_laps),
        motor_names=tuple(motor_names))
    return _finish(rec, path)


def load_replay_record(path: Path, motor_names: tuple[str, ...],
                       rms_per_peak: float) -> EnduranceRecord:
    """Signal table of ``powerctl replay --signals``; ``rms_per_peak`` = I_rms / I_pk."""
    header, data = _read_csv(path)
    if "time_s" not in header and "t_s" in header:
        raise InputError(f"--log {path}: this is a simulator signals.csv; pass its directory")
    cols = {c: _col(path, header, data, c) for c in REPLAY_COLUMNS}
    t = cols["time_s"]
    _check_time(path, t)
    names = tuple(m.lower() for m in motor_names)
    rms = np.vstack([
        np.abs(_col(path, header, data, f"phase_current_rms_a_{m}"))
        if f"phase_current_rms_a_{m}" in header
        else rms_per_peak * np.abs(_col(path, header, data, f"phase_current_peak_a_{m}"))
        for m in names])
    cool = np.vstack([_col(path, header, data, f"coolant_temp_c_{m}") for m in names])
    hot = np.vstack([_col(path, header, data, f"hottest_node_c_{m}") for m in names])
    cell = (_col(path, header, data, "cell_temp_max_c") if "cell_temp_max_c" in header
            else np.full(t.size, 25.0))
    speed = np.abs(cols["vehicle_speed_mps"])
    rec = EnduranceRecord(
        source=str(path), kind="replay", time_s=t, speed_mps=speed,
        pack_current_a=cols["pack_current_a"], pack_voltage_v=cols["pack_voltage_v"],
        motor_rms_a=rms, coolant_c=cool, cell_temp_c=cell, soc_pct=cols["soc_pct"],
        motor_temp_c=np.max(hot, axis=0), in_race=~long_stops(t, speed),
        motor_names=tuple(motor_names))
    return _finish(rec, path)


def _finish(rec: EnduranceRecord, path: Path) -> EnduranceRecord:
    rec = _resample(rec)
    if not rec.in_race.any():
        raise DataError(f"endurance record {path}: no race samples (no moving laps found)")
    if not math.isfinite(float(rec.soc_pct[0])) or not 0.0 < rec.soc_pct[0] <= 100.0:
        raise DataError(f"endurance record {path}: first soc_pct = {rec.soc_pct[0]}, "
                        "expected 0–100 %")
    return rec


def load_record(path: str | Path, motor_names: tuple[str, ...],
                rms_per_peak: float = 1.0) -> EnduranceRecord:
    """A ``sim endurance`` directory or a replay signal CSV (see the module docstring);
    ``rms_per_peak`` converts a replay table's peak phase current to RMS."""
    p = Path(path)
    if p.is_dir():
        return load_sim_record(p, motor_names)
    if not p.exists():
        raise InputError(f"--log {p}: no such file or directory, expected a `powerctl sim "
                         "endurance` output directory or a replay signal CSV")
    if p.suffix.lower() != ".csv":
        raise InputError(f"--log {p}: expected a `powerctl sim endurance` output directory or "
                         "the signal CSV of `powerctl replay LOG --signals S.csv` (a raw CAN "
                         "log must be replayed first)")
    return load_replay_record(p, motor_names, rms_per_peak)
