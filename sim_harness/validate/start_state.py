"""How much of a record's open-loop voltage error its unknown start state explains (a diagnostic).

The open-loop protocol starts every record at the reference start SoC with every RC branch at
0 V. A drive cycle that follows a charge and a rest starts with a polarised slow branch (τ of
hours: it has not relaxed), and its start SoC may differ from the reference. Here the start
state is fitted on the record itself (least squares on its evaluated samples, the model fixed):

* ``soc``: the start SoC alone;
* ``slow_branch``: the open-loop (slow) branches' voltage at the first sample alone [V], shared
  among them in proportion to their resistance at the first sample (their steady-state shares);
* ``both``: the two together.

Each fit is an oracle that reads the record (a restarted controller knows neither): it shows
whether a record's bias is a start state, which a start-state fit removes, or the model's own,
which it does not. Without a slow branch only the start SoC is fitted.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.params import CellParameters
from sim_harness.datasets.loaders import CellRecord

#: At most this many evaluated samples enter a fit (every k-th); the figures use all of them.
MAX_FIT_SAMPLES = 20_000
#: Search ranges: start SoC within this of the reference [fraction], slow voltage [V].
SOC_SPAN = 0.2
SLOW_V_BOUND = 0.3


def slow_shares(params: CellParameters, slow: tuple[bool, ...], soc: float,
                temp_c: float) -> list[float]:
    """Share of each RC branch in the slow voltage: R_k / Σ R_slow at (``soc``, ``temp_c``) for
    the slow branches, 0 for the others (all 0 without a slow branch)."""
    r = [float(t.evaluate(np.array([soc]), np.array([temp_c]))[0]) if s else 0.0
         for t, s in zip(params.r_rc_ohm, slow, strict=True)]
    total = sum(r)
    return [x / total for x in r] if total > 0.0 else [0.0] * len(r)


def _figures(err_v: np.ndarray) -> dict[str, float]:
    return {"rmse_mv": float(np.sqrt(np.mean(err_v ** 2))) * 1e3,
            "mean_mv": float(np.mean(err_v)) * 1e3}


def fit_start_state(params: CellParameters, record: CellRecord, soc0: float,
                    mask: np.ndarray, slow: tuple[bool, ...]) -> dict[str, Any] | None:
    """The three fits of the module docstring on ``record`` (measurement chain already applied)
    from the reference start SoC ``soc0``; ``slow`` marks the open-loop branches. Returns
    ``reference``, ``soc``, ``slow_branch`` and ``both`` (the last two None without a slow
    branch), each with ``rmse_mv`` and ``mean_mv`` (model − measured over ``mask``) and the
    fitted ``soc0`` / ``slow_branch_v0_mv``; None when no sample is evaluated."""
    from scipy.optimize import least_squares

    t, i, v, temp = record.time_s, record.current_a, record.voltage_v, record.temperature_c
    shares = slow_shares(params, slow, soc0, float(temp[0]))
    idx = np.flatnonzero(mask)
    fit_idx = idx[::max(1, -(-idx.size // MAX_FIT_SAMPLES))]  # ceil: at most the cap

    def error(s0: float, v_slow: float) -> np.ndarray:
        sim = simulate(params, t, i, temp, s0, [v_slow * w for w in shares])
        return np.asarray(sim.voltage_v - v)

    lo_soc, hi_soc = max(-0.05, soc0 - SOC_SPAN), min(1.2, soc0 + SOC_SPAN)
    x0_soc = min(max(soc0, lo_soc + 1e-9), hi_soc - 1e-9)

    def fitted(free_soc: bool, free_slow: bool) -> dict[str, float]:
        x0, lo, hi = [], [], []
        if free_soc:
            x0.append(x0_soc)
            lo.append(lo_soc)
            hi.append(hi_soc)
        if free_slow:
            x0.append(0.0)
            lo.append(-SLOW_V_BOUND)
            hi.append(SLOW_V_BOUND)

        def unpack(x: np.ndarray) -> tuple[float, float]:
            return (float(x[0]) if free_soc else soc0, float(x[-1]) if free_slow else 0.0)

        sol = least_squares(lambda x: error(*unpack(x))[fit_idx], x0, bounds=(lo, hi))
        s0, v_slow = unpack(sol.x)
        return {"soc0": s0, "slow_branch_v0_mv": v_slow * 1e3,
                **_figures(error(s0, v_slow)[idx])}

    if idx.size == 0:
        return None
    has_slow = any(slow)
    return {
        "reference": {"soc0": soc0, "slow_branch_v0_mv": 0.0, **_figures(error(soc0, 0.0)[idx])},
        "soc": fitted(True, False),
        "slow_branch": fitted(False, True) if has_slow else None,
        "both": fitted(True, True) if has_slow else None,
    }
