"""Loaders for measured cell records: Panasonic 18650PF ``.mat`` files and a generic CSV.

Every loader returns a :class:`CellRecord` in the project's convention: discharge current POSITIVE
(the Panasonic files log discharge negative; the sign is flipped here), time in s from the file's
start, voltage in V, cell temperature in °C.

Generic CSV: a header row with ``time_s, current_a, voltage_v, temperature_c`` (any order, extra
columns ignored) and optionally ``soc`` (fraction 0..1), discharge positive.

Every command that reads cell records (``fit battery``, ``validate battery``, ``diagnose battery``)
loads them with :func:`load_record`, so the same unit checks apply everywhere
(:func:`check_cell_units`): the current is plausible for the capacity (|I| ≤ ``MAX_C_RATE`` · Q,
else "mA given?"), voltages look like a cell's (``CELL_VOLTAGE_RANGE_V``, else "mV given?") and
temperatures lie in ``CELL_TEMPERATURE_RANGE_C`` (else "kelvin given?").
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.cli_contract import atomic_output
from controller.errors import DataError
from sim_harness.datasets.registry import Registry, sha256_of

CSV_COLUMNS = ("time_s", "current_a", "voltage_v", "temperature_c")

#: Largest plausible |current| of a cell record, in C (multiples of the capacity in Ah).
MAX_C_RATE = 40.0
#: Plausible terminal voltage of one cell [V].
CELL_VOLTAGE_RANGE_V = (0.5, 6.0)
#: Plausible cell temperature [°C].
CELL_TEMPERATURE_RANGE_C = (-60.0, 100.0)


@dataclass(frozen=True)
class CellRecord:
    """One measured cell record (arrays of equal length, time non-decreasing)."""

    name: str
    source: Path
    sha256: str
    time_s: np.ndarray
    current_a: np.ndarray  # discharge positive
    voltage_v: np.ndarray
    temperature_c: np.ndarray
    discharged_ah: np.ndarray | None = None  # tester's Ah counter, discharge positive
    soc: np.ndarray | None = None  # reference SoC fraction when the file carries one
    ambient_c: float | None = None  # nominal ambient (chamber) temperature when known
    dataset: str | None = None  # registry data set (e.g. "panasonic-18650pf") when registered

    def __len__(self) -> int:
        return int(self.time_s.size)

    @property
    def nominal_temperature_c(self) -> float:
        """The ambient when known, else the median measured cell temperature."""
        if self.ambient_c is not None:
            return self.ambient_c
        return float(np.median(self.temperature_c))

    def slice(self, start: int, stop: int) -> CellRecord:
        """Samples ``start:stop`` (time kept as in the file)."""
        s = slice(start, stop)
        return CellRecord(
            name=self.name,
            source=self.source,
            sha256=self.sha256,
            time_s=self.time_s[s],
            current_a=self.current_a[s],
            voltage_v=self.voltage_v[s],
            temperature_c=self.temperature_c[s],
            discharged_ah=None if self.discharged_ah is None else self.discharged_ah[s],
            soc=None if self.soc is None else self.soc[s],
            ambient_c=self.ambient_c,
            dataset=self.dataset,
        )


def _check_arrays(path: Path, record: CellRecord) -> CellRecord:
    n = record.time_s.size
    if n < 2:
        raise DataError(f"{path}: fewer than 2 samples")
    for label, arr in (
        ("current", record.current_a),
        ("voltage", record.voltage_v),
        ("temperature", record.temperature_c),
    ):
        if arr.size != n:
            raise DataError(f"{path}: {label} has {arr.size} samples, time has {n}")
        if not np.all(np.isfinite(arr)):
            raise DataError(f"{path}: {label} contains non-finite values")
    if not np.all(np.isfinite(record.time_s)):
        raise DataError(f"{path}: time contains non-finite values")
    if np.any(np.diff(record.time_s) < 0.0):
        raise DataError(f"{path}: time goes backwards (expected non-decreasing time_s)")
    return record


def check_cell_units(name: str, current_a: np.ndarray, voltage_v: np.ndarray,
                     temperature_c: np.ndarray, capacity_ah: float | None) -> None:
    """DataError (one line) when a column is evidently in the wrong unit (mA, mV, K); the
    current check needs the cell capacity [Ah] and is skipped without one."""
    if capacity_ah is not None:
        i_max = float(np.max(np.abs(current_a)))
        if i_max > MAX_C_RATE * capacity_ah:
            raise DataError(f"{name}: |current_a| reaches {i_max:g}, more than {MAX_C_RATE:g} C "
                            f"for {capacity_ah:g} Ah — mA given? expected A (discharge positive)")
    v_lo, v_hi = float(np.min(voltage_v)), float(np.max(voltage_v))
    lo, hi = CELL_VOLTAGE_RANGE_V
    if v_hi > hi or v_lo < lo:
        raise DataError(f"{name}: voltage_v spans {v_lo:g}..{v_hi:g}, expected a cell voltage "
                        f"{lo:g}–{hi:g} V (mV given?)")
    t_lo, t_hi = float(np.min(temperature_c)), float(np.max(temperature_c))
    lo, hi = CELL_TEMPERATURE_RANGE_C
    if t_hi > hi or t_lo < lo:
        raise DataError(f"{name}: temperature_c spans {t_lo:g}..{t_hi:g}, expected {lo:g}…{hi:g} "
                        "°C (kelvin given?)")


def _mat_column(meas: np.void, field: str, path: Path) -> np.ndarray:
    names = meas.dtype.names or ()
    if field not in names:
        listed = ", ".join(names)
        raise DataError(f"{path}: struct 'meas' has no field {field!r} (fields: {listed})")
    return np.asarray(meas[field], dtype=float).ravel()


def load_panasonic_mat(
    path: str | Path, ambient_c: float | None = None, dataset: str | None = None
) -> CellRecord:
    """Load a Panasonic 18650PF ``.mat`` (struct ``meas``), current made discharge-positive."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"data file not found: {p}")
    import scipy.io
    from scipy.io.matlab import MatReadError

    try:
        mat = scipy.io.loadmat(str(p))
    except (MatReadError, ValueError, OSError, TypeError, NotImplementedError) as exc:
        raise DataError(f"{p}: not a readable MATLAB .mat file ({exc})") from None
    if "meas" not in mat:
        raise DataError(f"{p}: no struct 'meas' (expected a Panasonic 18650PF record)")
    try:
        meas = mat["meas"][0, 0]
    except (IndexError, TypeError):
        raise DataError(f"{p}: 'meas' is not a struct") from None
    time_s = _mat_column(meas, "Time", p)
    temp = _mat_column(meas, "Battery_Temp_degC", p)
    if temp.size != time_s.size:  # empty thermocouple column: fall back to the chamber
        temp = _mat_column(meas, "Chamber_Temp_degC", p)
    record = CellRecord(
        name=p.stem,
        source=p,
        sha256=sha256_of(p),
        time_s=time_s - time_s[0] if time_s.size else time_s,
        current_a=-_mat_column(meas, "Current", p),
        voltage_v=_mat_column(meas, "Voltage", p),
        temperature_c=temp,
        discharged_ah=-_mat_column(meas, "Ah", p),
        ambient_c=ambient_c,
        dataset=dataset,
    )
    return _check_arrays(p, record)


def read_numeric_csv(
    path: Path, what: str, required: tuple[str, ...], optional: tuple[str, ...] = ()
) -> tuple[list[str], list[list[float]]]:
    """(the columns read, their rows as finite numbers) of a UTF-8 CSV with a header row: every
    ``required`` column and each ``optional`` one the header has, in that order (any column
    order in the file, extra columns ignored, blank lines skipped). ``DataError`` with one line
    naming the file (``what``: "data file", "OCV file"), the line and the columns otherwise."""
    if not path.is_file():
        raise DataError(f"{what} not found: {path}")
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = [h.strip() for h in next(reader, [])]
            missing = [c for c in required if c not in header]
            if missing:
                extra = "".join(f" [, {c}]" for c in optional)
                raise DataError(
                    f"{path}: missing column(s) {', '.join(missing)} (expected header "
                    f"{', '.join(required)}{extra})"
                )
            wanted = [*required, *(c for c in optional if c in header)]
            idx = [header.index(c) for c in wanted]
            rows: list[list[float]] = []
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                try:
                    values = [float(row[i]) for i in idx]
                except (IndexError, ValueError):
                    raise DataError(
                        f"{path} line {lineno}: expected numbers in columns {', '.join(wanted)}"
                    ) from None
                if not all(math.isfinite(v) for v in values):
                    raise DataError(f"{path} line {lineno}: non-finite value")
                rows.append(values)
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a UTF-8 text CSV") from None
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror}") from None
    return wanted, rows


def load_csv_record(path: str | Path) -> CellRecord:
    """Load a generic CSV (``time_s, current_a, voltage_v, temperature_c`` [, ``soc``])."""
    p = Path(path)
    columns, rows = read_numeric_csv(p, "data file", CSV_COLUMNS, ("soc",))
    if len(rows) < 2:
        raise DataError(f"{p}: fewer than 2 data rows")
    data = np.asarray(rows, dtype=float)
    soc = data[:, columns.index("soc")] if "soc" in columns else None
    if soc is not None and (np.any(soc < -0.05) or np.any(soc > 1.05)):
        found = f"{soc.min():g}..{soc.max():g}"
        raise DataError(f"{p}: column soc must be a fraction 0..1 (found {found})")
    record = CellRecord(
        name=p.stem,
        source=p,
        sha256=sha256_of(p),
        time_s=data[:, 0] - data[0, 0],
        current_a=data[:, 1],
        voltage_v=data[:, 2],
        temperature_c=data[:, 3],
        soc=soc,
    )
    return _check_arrays(p, record)


def write_csv_record(record: CellRecord, path: str | Path) -> int:
    """Write ``record`` as the generic CSV (:data:`CSV_COLUMNS`, discharge-positive current, time
    from the record's start; ``soc`` too when the record has one); return the rows written.
    Ten significant digits: the values read back equal the record's to the logged resolution."""
    cols = [record.time_s, record.current_a, record.voltage_v, record.temperature_c]
    names = list(CSV_COLUMNS)
    if record.soc is not None:
        cols.append(record.soc)
        names.append("soc")
    with atomic_output(path) as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in zip(*(c.tolist() for c in cols), strict=True):
            w.writerow([f"{x:.10g}" for x in row])
    return len(record)


def load_record(path: str | Path, registry: Registry | None = None,
                capacity_ah: float | None = None) -> CellRecord:
    """Load ``.mat`` or ``.csv`` by suffix, unit-checked (:func:`check_cell_units`; the current
    against ``capacity_ah`` [Ah] when given); registered files are checked against their sha256."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"data file not found: {p}" if not p.exists()
                        else f"{p}: not a file, expected a .mat or .csv cell record")
    suffix = p.suffix.lower()
    if suffix == ".mat":
        entry = registry.lookup(p) if registry is not None else None
        if entry is not None:
            registry.verify(entry)  # type: ignore[union-attr]
        record = (load_panasonic_mat(p) if entry is None
                  else load_panasonic_mat(p, ambient_c=entry.ambient_c, dataset=entry.dataset))
    elif suffix == ".csv":
        record = load_csv_record(p)
    else:
        raise DataError(f"{p}: unsupported data file type {suffix!r} (expected .mat or .csv)")
    check_cell_units(str(p), record.current_a, record.voltage_v, record.temperature_c,
                     capacity_ah)
    return record
