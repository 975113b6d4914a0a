"""Battery inputs of ``powerctl diagnose battery``: cell records, checked and prepared.

The records are read by the one cell-record loader of the project
(:func:`sim_harness.datasets.loaders.load_record`, as ``validate battery`` and ``fit battery`` do):
the generic CSV (``time_s, current_a`` discharge positive [A], ``voltage_v, temperature_c``) or a
Panasonic 18650PF ``.mat`` file. Checks (one-line ``DataError`` each): the columns exist, every
value is a finite number, time never goes backwards, and the unit checks of
:func:`~sim_harness.datasets.loaders.check_cell_units` (current ≤ ``MAX_C_RATE`` · Q, else "mA
given?"; a cell's voltage, else "mV given?"; −60…100 °C, else "kelvin given?").

Records sampled faster than the fit period (``FIT_PERIOD_S`` unless the caller — ``powerctl
diagnose battery --fit-period-s`` — gives another) are block-averaged to it (charge and mean
voltage kept) so that a fit stays fast; samples at the lower voltage limit (and 30 s after) are
left out of every score (the tester holds the cell there).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.errors import DataError
from sim_harness.datasets.loaders import check_cell_units, load_record
from sim_harness.diagnose.battery import CellData
from sim_harness.validate.metrics import limit_mask

FIT_PERIOD_S = 1.0


def check_cell_arrays(name: str, time_s: np.ndarray, current_a: np.ndarray,
                      voltage_v: np.ndarray, temperature_c: np.ndarray,
                      capacity_ah: float) -> None:
    """Raise DataError (one line) for non-finite values, time going backwards and the unit
    checks every cell-record reader applies (``datasets.loaders.check_cell_units``)."""
    for label, arr in (("time_s", time_s), ("current_a", current_a), ("voltage_v", voltage_v),
                       ("temperature_c", temperature_c)):
        if not np.all(np.isfinite(arr)):
            k = int(np.argmax(~np.isfinite(arr)))
            raise DataError(f"{name}: column {label} has a non-finite value (NaN) at data row "
                            f"{k + 1}, expected numbers")
    d = np.diff(time_s)
    if np.any(d < 0.0):
        k = int(np.argmax(d < 0.0))
        raise DataError(f"{name}: time_s goes backwards at data row {k + 2} "
                        f"({time_s[k]:g} → {time_s[k + 1]:g} s), expected non-decreasing time")
    check_cell_units(name, current_a, voltage_v, temperature_c, capacity_ah)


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


def load_cell_data(path: str | Path, capacity_ah: float, voltage_min_v: float,
                   fit_period_s: float = FIT_PERIOD_S) -> CellData:
    """Load (:func:`sim_harness.datasets.loaders.load_record`: generic CSV or Panasonic
    ``.mat``, the same reader and checks as ``validate battery``) and prepare one cell record
    (block means over ``fit_period_s`` [s])."""
    p = Path(path)
    try:
        rec = load_record(p, capacity_ah=capacity_ah)
    except DataError as exc:
        msg = str(exc)
        if "non-finite" in msg:
            raise DataError(f"{msg} (NaN), expected numbers in time_s, current_a, voltage_v, "
                            "temperature_c") from None
        raise
    return prepare(str(p), rec.time_s, rec.current_a, rec.voltage_v, rec.temperature_c,
                   capacity_ah, voltage_min_v, fit_period_s)
