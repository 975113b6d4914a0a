"""Battery inputs of ``powerctl diagnose battery``: the generic cell CSV, checked and prepared.

CSV columns ``time_s, current_a`` (discharge positive, A), ``voltage_v, temperature_c``. Checks
(one-line ``DataError`` each): the columns exist, every value is a finite number, time strictly
increases, the current is plausible for the capacity (|I| ≤ ``MAX_C_RATE`` · Q: larger values are
taken as mA), voltages look like a cell's (0.5–6 V: larger values are taken as mV), temperatures
lie within −60…100 °C (larger values are taken as kelvin).

Records sampled faster than the fit period (``FIT_PERIOD_S`` unless the caller — ``powerctl
diagnose battery --fit-period-s`` — gives another) are block-averaged to it (charge and mean
voltage kept) so that a fit stays fast; samples at the lower voltage limit (and 30 s after) are
left out of every score (the tester holds the cell there).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.errors import DataError
from sim_harness.datasets.loaders import load_csv_record
from sim_harness.diagnose.battery import CellData
from sim_harness.validate.metrics import limit_mask

MAX_C_RATE = 40.0
FIT_PERIOD_S = 1.0


def check_cell_arrays(name: str, time_s: np.ndarray, current_a: np.ndarray,
                      voltage_v: np.ndarray, temperature_c: np.ndarray,
                      capacity_ah: float) -> None:
    """Raise DataError (one line) for the unit and ordering problems of the module docstring."""
    for label, arr in (("time_s", time_s), ("current_a", current_a), ("voltage_v", voltage_v),
                       ("temperature_c", temperature_c)):
        if not np.all(np.isfinite(arr)):
            k = int(np.argmax(~np.isfinite(arr)))
            raise DataError(f"{name}: column {label} has a non-finite value (NaN) at data row "
                            f"{k + 1}, expected numbers")
    d = np.diff(time_s)
    if np.any(d <= 0.0):
        k = int(np.argmax(d <= 0.0))
        raise DataError(f"{name}: time_s not strictly increasing at data row {k + 2} "
                        f"({time_s[k]:g} → {time_s[k + 1]:g} s)")
    i_max = float(np.max(np.abs(current_a)))
    if i_max > MAX_C_RATE * capacity_ah:
        raise DataError(f"{name}: |current_a| reaches {i_max:g}, more than {MAX_C_RATE:g} C for "
                        f"{capacity_ah:g} Ah — mA given? expected A (discharge positive)")
    v_lo, v_hi = float(np.min(voltage_v)), float(np.max(voltage_v))
    if v_hi > 6.0 or v_lo < 0.5:
        raise DataError(f"{name}: voltage_v spans {v_lo:g}..{v_hi:g}, expected a cell voltage "
                        "0.5–6 V (mV given?)")
    t_lo, t_hi = float(np.min(temperature_c)), float(np.max(temperature_c))
    if t_hi > 100.0 or t_lo < -60.0:
        raise DataError(f"{name}: temperature_c spans {t_lo:g}..{t_hi:g}, expected −60…100 °C "
                        "(kelvin given?)")


def decimate(time_s: np.ndarray, cols: list[np.ndarray],
             period_s: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """Block means over ``period_s`` (time: block end) when sampled faster; else unchanged."""
    dt = float(np.median(np.diff(time_s)))
    k = round(period_s / dt)
    if k <= 1:
        return time_s, cols
    n = (time_s.size // k) * k
    t = time_s[k - 1:n:k]
    return t, [c[:n].reshape(-1, k).mean(axis=1) for c in cols]


def prepare(name: str, time_s: np.ndarray, current_a: np.ndarray, voltage_v: np.ndarray,
            temperature_c: np.ndarray, capacity_ah: float, voltage_min_v: float,
            fit_period_s: float = FIT_PERIOD_S) -> CellData:
    """Checked record, block-averaged to ``fit_period_s`` [s], with its evaluation mask."""
    check_cell_arrays(name, time_s, current_a, voltage_v, temperature_c, capacity_ah)
    t, (i, v, temp) = decimate(time_s, [current_a, voltage_v, temperature_c], fit_period_s)
    t = t - t[0]
    mask = limit_mask(t, v, voltage_min_v)
    if int(mask.sum()) < 20:
        raise DataError(f"{name}: fewer than 20 usable samples (away from the voltage limit)")
    return CellData(name=name, time_s=t, current_a=i, voltage_v=v, temperature_c=temp,
                    mask=mask)


def load_cell_csv(path: str | Path, capacity_ah: float, voltage_min_v: float,
                  fit_period_s: float = FIT_PERIOD_S) -> CellData:
    """Load and prepare a generic cell CSV (block means over ``fit_period_s`` [s])."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"data file not found: {p}")
    try:
        rec = load_csv_record(p)
    except DataError as exc:
        msg = str(exc)
        if "non-finite" in msg:
            raise DataError(f"{msg} (NaN), expected numbers in time_s, current_a, voltage_v, "
                            "temperature_c") from None
        raise
    # load_csv_record shifts time to start at 0; keep the raw order check on differences
    return prepare(str(p), rec.time_s, rec.current_a, rec.voltage_v, rec.temperature_c,
                   capacity_ah, voltage_min_v, fit_period_s)
