"""Does a surface-concentration state explain the end-of-discharge knee? (issue 7, experiment)

    .venv/bin/python tools/experiments/surface_concentration.py \\
        --params config/cells/panasonic_18650pf_diagnosed.json --temperature 25 \\
        [--cal Cycle_1] [--states 1] [--tau-range 5 20000] [--json OUT]

The lead it tests: near the end of discharge the measured voltage falls far below the model's
(up to +300 mV model − measured on HWFET at reference SoC 0.05, ``residual_budget.py``), and in
regen at low SoC the measured voltage rises less than the model's. Both fit a cell whose
particle surface is more depleted than its bulk: the OCV is felt at the surface SoC
z_s = z − Δz, where the OCV curve is steep. Model (cell level, discharge positive)::

    Δz_m[k] = e^(−Δt/τ_m) Δz_m[k−1] + (1 − e^(−Δt/τ_m)) κ_m · I[k] / Q     (Δz_m[0] = 0)
    V[k]    = V_file[k] + OCV(z[k] − Σ_m Δz_m[k], T[k]) − OCV(z[k], T[k])

κ_m [h] is the steady surface-SoC drop per C-rate, τ_m [s] its time constant, z the model's own
SoC, V_file the parameter file's open-loop voltage (validate's ``open_loop``: same records,
measurement chain, reference start SoC and evaluation mask). Δz depends on the current only, so
adding the term after the simulation is exact. In mid SoC the term acts like one more RC branch
of resistance κ OCV′(z)/Q, an overpotential the file's tables already hold; so the file's R0 and
RC-branch tables are refitted with it, as one scale factor each (``--states 0``: the scales
alone, the control that shows what the state itself adds).

Fitted by least squares on the ``--cal`` cycles (validate's mask), scored on every drive cycle at
the temperature (the figure ``powerctl validate battery --drive-cycles`` would give for the
refitted model). Prints the fitted values and a table: per cycle the file's RMSE, and the
refitted model's. Bad input → one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
EXPERIMENTS = Path(__file__).resolve().parent
if str(EXPERIMENTS) not in sys.path:
    sys.path.insert(0, str(EXPERIMENTS))

from residual_budget import PANASONIC_DRIVE_CYCLES, drive_cycle_files  # noqa: E402

from controller.battery.ecm import first_order_recursion  # noqa: E402
from controller.battery.params import CellParameters, load_cell_parameters  # noqa: E402
from controller.battery.tables import Table2D  # noqa: E402
from controller.errors import DataError, InputError  # noqa: E402
from sim_harness.datasets.loaders import CellRecord, load_record  # noqa: E402
from sim_harness.datasets.registry import drive_cycle_name  # noqa: E402

#: bounds of the fitted values: log scale factor of each table, κ [h], τ [s]
SCALE_BOUNDS = (math.log(0.05), math.log(3.0))
KAPPA_BOUNDS_H = (1e-6, 0.3)
TAU_BOUNDS_S = (5.0, 2e4)
#: start values (κ [h], τ [s]) of the first state; further states start 10× slower
STARTS = ((0.01, 60.0), (0.03, 300.0), (0.03, 1500.0))


def scaled_params(params: CellParameters, log_scales: np.ndarray) -> CellParameters:
    """``params`` with R0 and every RC-branch resistance table times exp(log_scales)."""
    s = np.exp(log_scales)

    def sc(t: Table2D, f: float) -> Table2D:
        return Table2D(t.soc_grid, t.temp_grid_c, np.asarray(t.values) * f)

    return dataclasses.replace(
        params, r0_ohm=sc(params.r0_ohm, float(s[0])),
        r_rc_ohm=tuple(sc(t, float(f)) for t, f in zip(params.r_rc_ohm, s[1:], strict=True)))


def model_error_v(params: CellParameters, record: CellRecord, log_scales: np.ndarray,
                  states: list[tuple[float, float]]) -> np.ndarray:
    """Model − measured [V] on validate's mask for the scaled file plus the states (κ_h, τ_s)."""
    from sim_harness.validate.runner import open_loop

    p = scaled_params(params, log_scales)
    run = open_loop(p, record)
    err = np.array(run.error_v, dtype=float)
    if states:
        rec = run.record
        c_rate = rec.current_a / float(p.capacity_ah(rec.nominal_temperature_c))
        err += concentration_term_v(p.ocv_v, rec.time_s, c_rate, run.sim.soc, rec.temperature_c,
                                    states)
    return err[run.mask]


def concentration_term_v(ocv: Table2D, time_s: np.ndarray, c_rate_per_h: np.ndarray,
                         soc: np.ndarray, temp_c: np.ndarray,
                         states: list[tuple[float, float]]) -> np.ndarray:
    """OCV(z − Σ Δz_m) − OCV(z) [V] per sample (module docstring) for the C-rate [1/h,
    discharge positive], the model SoC z and the states (κ [h], τ [s]); SoC clipped to 0–1."""
    dt = np.zeros_like(time_s)
    dt[1:] = np.diff(time_s)
    dz = np.zeros_like(time_s)
    for kappa_h, tau_s in states:
        g = dt / tau_s
        dz += first_order_recursion(g, -np.expm1(-g) * kappa_h * c_rate_per_h, 0.0)
    return np.asarray(ocv.evaluate(np.clip(soc - dz, 0.0, 1.0), temp_c)
                      - ocv.evaluate(np.clip(soc, 0.0, 1.0), temp_c), dtype=float)


def unpack(x: np.ndarray, n_tables: int, n_states: int) -> tuple[np.ndarray, list[tuple[float,
                                                                                        float]]]:
    """Log scale factors and the (κ [h], τ [s]) of each state from the fitted vector."""
    states = [(math.exp(x[n_tables + 2 * m]), math.exp(x[n_tables + 2 * m + 1]))
              for m in range(n_states)]
    return x[:n_tables], states


def fit(params: CellParameters, cal: list[CellRecord], n_states: int,
        tau_bounds_s: tuple[float, float] = TAU_BOUNDS_S) -> np.ndarray:
    """Least-squares fit (several starts) of the scales and the states (τ within
    ``tau_bounds_s``) on the CAL records."""
    from scipy.optimize import least_squares

    n_tables = 1 + params.n_rc
    tau_lo, tau_hi = math.log(tau_bounds_s[0]), math.log(tau_bounds_s[1])
    lo = [SCALE_BOUNDS[0]] * n_tables + [math.log(KAPPA_BOUNDS_H[0]), tau_lo] * n_states
    hi = [SCALE_BOUNDS[1]] * n_tables + [math.log(KAPPA_BOUNDS_H[1]), tau_hi] * n_states

    def residual(x: np.ndarray) -> np.ndarray:
        scales, states = unpack(x, n_tables, n_states)
        return np.concatenate([model_error_v(params, r, scales, states) for r in cal])

    best: Any = None
    for kappa_h, tau_s in STARTS[: 1 if n_states == 0 else len(STARTS)]:
        x0 = [0.0] * n_tables
        for m in range(n_states):
            tau0 = min(max(math.log(tau_s * 10.0**m), tau_lo + 1e-6), tau_hi - 1e-6)
            x0 += [math.log(kappa_h / (1 + m)), tau0]
        sol = least_squares(residual, np.asarray(x0), bounds=(lo, hi), diff_step=1e-3,
                            max_nfev=200)
        if best is None or sol.cost < best.cost:
            best = sol
    return np.asarray(best.x)


def rmse_mv(err_v: np.ndarray) -> float:
    """RMSE [mV]."""
    return 1e3 * float(np.sqrt(np.mean(err_v**2)))


def run(params_path: Path, temperature_c: float, cal_names: list[str], n_states: int,
        json_out: Path | None, tau_bounds_s: tuple[float, float] = TAU_BOUNDS_S) -> int:
    """Fit, score every cycle, print the table (and write JSON)."""
    params = load_cell_parameters(params_path)
    files, registry = drive_cycle_files(temperature_c)
    records = [load_record(f, registry) for f in files]
    order = {c: n for n, c in enumerate(PANASONIC_DRIVE_CYCLES)}
    records.sort(key=lambda r: order.get(drive_cycle_name(r.name), len(order)))
    names = [drive_cycle_name(r.name) for r in records]
    missing = sorted(set(cal_names) - set(names))
    if missing:
        raise InputError(f"--cal: no {temperature_c:g} °C cycle '{missing[0]}' "
                         f"(expected one of {names})")
    cal = [r for r, n in zip(records, names, strict=True) if n in cal_names]
    if not 0.0 < tau_bounds_s[0] < tau_bounds_s[1]:
        raise InputError(f"--tau-range: need 0 < LO < HI [s], got {tau_bounds_s}")
    x = fit(params, cal, n_states, tau_bounds_s)
    n_tables = 1 + params.n_rc
    scales, states = unpack(x, n_tables, n_states)
    zero = np.zeros(n_tables)
    before = [rmse_mv(model_error_v(params, r, zero, [])) for r in records]
    after = [rmse_mv(model_error_v(params, r, scales, states)) for r in records]
    print(f"## {params_path.name} at {temperature_c:g} °C, refitted on {', '.join(cal_names)}: "
          f"{n_states} surface-concentration state(s) "
          f"(tau {tau_bounds_s[0]:g}–{tau_bounds_s[1]:g} s) "
          "+ a scale on R0 and each RC branch\n")
    print("table scales (R0, R_1..R_n): " + ", ".join(f"{v:.3f}" for v in np.exp(scales)))
    for m, (kappa_h, tau_s) in enumerate(states):
        print(f"state {m + 1}: kappa = {kappa_h:.4g} h (surface-SoC drop per C-rate), "
              f"tau = {tau_s:.4g} s")
    print("\n| cycle | file RMSE mV | refitted RMSE mV |\n| --- | --- | --- |")
    for n, b, a in zip(names, before, after, strict=True):
        print(f"| {n}{' (CAL)' if n in cal_names else ''} | {b:.2f} | {a:.2f} |")
    print(f"| mean | {np.mean(before):.2f} | {np.mean(after):.2f} |")
    if json_out is not None:
        json_out.write_text(json.dumps({
            "params": str(params_path), "temperature_c": temperature_c, "cal": cal_names,
            "table_scales": [float(v) for v in np.exp(scales)],
            "states": [{"kappa_h": k, "tau_s": t} for k, t in states],
            "tau_range_s": list(tau_bounds_s),
            "rmse_mv": {n: {"file": b, "refitted": a}
                        for n, b, a in zip(names, before, after, strict=True)},
            "mean_rmse_mv": {"file": float(np.mean(before)), "refitted": float(np.mean(after))},
        }, indent=2) + "\n", encoding="utf-8")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--params", type=Path, required=True, help="cell parameter file (JSON)")
    ap.add_argument("--temperature", type=float, default=25.0, help="ambient [°C]")
    ap.add_argument("--cal", default="Cycle_1", help="comma-separated fitting cycles")
    ap.add_argument("--states", type=int, default=1, choices=(0, 1, 2),
                    help="surface-concentration states (0: table scales only)")
    ap.add_argument("--tau-range", type=float, nargs=2, default=TAU_BOUNDS_S,
                    metavar=("LO", "HI"), help="bounds of every state's tau [s]")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)
    try:
        return run(args.params, args.temperature, [c for c in args.cal.split(",") if c],
                   args.states, args.json, tuple(args.tau_range))
    except (InputError, DataError) as exc:
        print(f"surface_concentration: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
