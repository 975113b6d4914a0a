"""Does a surface-concentration state explain the end-of-discharge knee? (an experiment)

    .venv/bin/python tools/experiments/surface_concentration.py \\
        --params config/cells/panasonic_18650pf_diagnosed.json --temperature 25 \\
        [--cal Cycle_1|all] [--states 1] [--tau-range 5 20000] [--lag] [--charge-ramp]
        [--json OUT]

The lead it tests: near the end of discharge the measured voltage falls far below the model's
(up to +300 mV model − measured on HWFET at reference SoC 0.05, ``powerctl diagnose battery
--budget``), and in regen at low SoC the measured voltage rises less than the model's. Both fit
a cell whose particle surface is more depleted than its bulk: the OCV is felt at the surface SoC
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

Two optional effects (off by default; off, the model is exactly the above):

* ``--lag``: the model current is a first-order low-pass of the chain-applied record current
  (after the file's current gain/offset), τ_lag [s] fitted within 0.01–2 s::

      i_m[k] = e^(−Δt/τ_lag) i_m[k−1] + (1 − e^(−Δt/τ_lag)) i[k]     (i_m[0] = i[0])

  i_m drives R0 and the RC branches; the concentration state sees the same lag of the logged
  current (I above, which has no gain/offset). Simplification: the SoC (table
  look-up point, coulomb count, hysteresis) stays open_loop's, from the unlagged current;
  lagging would change it by ≤ |ΔI| τ_lag / Q (< 0.4 %), transiently.
* ``--charge-ramp``: on charge (i_m < 0) the current fed to R0 (and its charge-transfer law,
  ``extensions``) and to the charge-transfer RC branches (the first ``extensions.ct_branches``)
  is ρ(z) i_m, with ρ(z) = ρ_low + (ρ_high − ρ_low) min(z / 0.2, 1), z the model SoC; the knee
  0.2 is fixed, ρ_low and ρ_high are fitted (bounds 0.2–5). The slower branches see i_m.

With either effect the voltage is ``simulate``'s equations re-evaluated at open_loop's SoC
(``effects_voltage_v``; identical to ``simulate`` with no lag and ρ = 1, a test pins it), since
``simulate`` drives its SoC and every branch with one current.

With either effect the fit is staged within the one run: first the structure without them
(the usual starts), then the full structure from that solution (τ_lag 0.2 s, ρ 1), so one
command is deterministic. ``--cal all`` fits on every cycle, i.e. on the scored data (labelled
so in the output: an upper bound, not a prediction).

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

from controller.battery.ecm import first_order_recursion  # noqa: E402
from controller.battery.extensions import (  # noqa: E402
    ct_branch_current_vectorised,
    extra_voltage_vectorised,
)
from controller.battery.params import CellParameters, load_cell_parameters  # noqa: E402
from controller.battery.tables import Table2D  # noqa: E402
from controller.errors import DataError, InputError  # noqa: E402
from sim_harness.datasets.loaders import CellRecord, load_record  # noqa: E402
from sim_harness.datasets.registry import (  # noqa: E402
    PANASONIC_DRIVE_CYCLES,
    drive_cycle_files,
    drive_cycle_name,
)

#: bounds of the fitted values: log scale factor of each table, κ [h], τ [s]
SCALE_BOUNDS = (math.log(0.05), math.log(3.0))
KAPPA_BOUNDS_H = (1e-6, 0.3)
TAU_BOUNDS_S = (5.0, 2e4)
#: start values (κ [h], τ [s]) of the first state; further states start 10× slower
STARTS = ((0.01, 60.0), (0.03, 300.0), (0.03, 1500.0))
#: bounds of τ_lag [s] and of ρ_low, ρ_high; the SoC below which the charge ramp falls
LAG_BOUNDS_S = (0.01, 2.0)
RHO_BOUNDS = (0.2, 5.0)
RAMP_KNEE_SOC = 0.2
#: start of τ_lag [s] in the second fit stage
LAG_START_S = 0.2


def scaled_params(params: CellParameters, log_scales: np.ndarray) -> CellParameters:
    """``params`` with R0 and every RC-branch resistance table times exp(log_scales)."""
    s = np.exp(log_scales)

    def sc(t: Table2D, f: float) -> Table2D:
        return Table2D(t.soc_grid, t.temp_grid_c, np.asarray(t.values) * f)

    return dataclasses.replace(
        params, r0_ohm=sc(params.r0_ohm, float(s[0])),
        r_rc_ohm=tuple(sc(t, float(f)) for t, f in zip(params.r_rc_ohm, s[1:], strict=True)))


def model_error_v(params: CellParameters, record: CellRecord, log_scales: np.ndarray,
                  states: list[tuple[float, float]], lag_s: float | None = None,
                  rho: tuple[float, float] | None = None) -> np.ndarray:
    """Model − measured [V] on validate's mask for the scaled file plus the states (κ_h, τ_s),
    optionally with the current lag τ_lag [s] and the charge ramp (ρ_low, ρ_high)."""
    from sim_harness.validate.runner import open_loop

    p = scaled_params(params, log_scales)
    run = open_loop(p, record)
    rec = run.record
    if lag_s is None and rho is None:
        err = np.array(run.error_v, dtype=float)
    else:
        err = effects_voltage_v(p, run, lag_s, rho) - rec.voltage_v
    if states:
        current_a = (rec.current_a if lag_s is None
                     else lagged_current_a(rec.time_s, rec.current_a, lag_s))
        c_rate = current_a / float(p.capacity_ah(rec.nominal_temperature_c))
        err += concentration_term_v(p.ocv_v, rec.time_s, c_rate, run.sim.soc, rec.temperature_c,
                                    states)
    return np.asarray(err[run.mask])


def lagged_current_a(time_s: np.ndarray, current_a: np.ndarray, lag_s: float) -> np.ndarray:
    """First-order low-pass [A] of ``current_a`` with time constant ``lag_s`` [s] (module
    docstring), starting at current_a[0]."""
    dt = np.zeros_like(time_s)
    dt[1:] = np.diff(time_s)
    g = dt / lag_s
    return first_order_recursion(g, -np.expm1(-g) * current_a, float(current_a[0]))


def charge_ramp(soc: np.ndarray, rho: tuple[float, float]) -> np.ndarray:
    """ρ(z) = ρ_low + (ρ_high − ρ_low) min(z / RAMP_KNEE_SOC, 1) per sample (SoC clipped ≥ 0)."""
    rho_low, rho_high = rho
    return rho_low + (rho_high - rho_low) * np.minimum(np.maximum(soc, 0.0) / RAMP_KNEE_SOC, 1.0)


def effects_voltage_v(p: CellParameters, run: Any, lag_s: float | None,
                      rho: tuple[float, float] | None) -> np.ndarray:
    """Terminal voltage [V] of ``simulate``'s equations at open_loop's SoC (``run``) with the
    lagged model current and the charge ramp (module docstring)."""
    rec, sim = run.record, run.sim
    t, temp, soc = rec.time_s, rec.temperature_c, np.asarray(sim.soc)
    ext = p.extensions
    i = np.asarray(rec.current_a, dtype=float)
    if ext is not None:
        i = ext.current_gain * i + ext.current_offset_a
    if lag_s is not None:
        i = lagged_current_a(t, i, lag_s)
    i_fast = i if rho is None else np.where(i < 0.0, charge_ramp(soc, rho) * i, i)
    soc_prev = np.concatenate(([float(run.soc_ref[0])], soc[:-1]))
    dt = np.zeros_like(t)
    dt[1:] = np.diff(t)
    r0 = p.r0_ohm.evaluate(soc, temp)
    n_ct = 0 if ext is None else ext.ct_branches
    voltage = p.ocv_v.evaluate(soc, temp) - r0 * i_fast
    for k, (r_t, tau_t) in enumerate(zip(p.r_rc_ohm, p.tau_rc_s, strict=True)):
        r_k = r_t.evaluate(soc_prev, temp)
        g = dt / tau_t.evaluate(soc_prev, temp)
        i_k = (i if ext is None or k >= n_ct
               else ct_branch_current_vectorised(ext, i_fast, r_k, temp))
        voltage = voltage - first_order_recursion(g, -r_k * np.expm1(-g) * i_k, 0.0)
    if ext is not None:
        h = sim.hysteresis if sim.hysteresis is not None else np.zeros_like(t)
        voltage = voltage + extra_voltage_vectorised(ext, i_fast, r0, h, temp)
    return np.asarray(voltage, dtype=float)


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


def unpack_effects(x: np.ndarray, n_tables: int, n_states: int, lag: bool,
                   ramp: bool) -> tuple[float | None, tuple[float, float] | None]:
    """τ_lag [s] (or None) and (ρ_low, ρ_high) (or None) from the fitted vector (after the
    states: ln τ_lag if ``lag``, then ln ρ_low, ln ρ_high if ``ramp``)."""
    k = n_tables + 2 * n_states
    lag_s = math.exp(x[k]) if lag else None
    k += int(lag)
    rho = (math.exp(x[k]), math.exp(x[k + 1])) if ramp else None
    return lag_s, rho


def fit(params: CellParameters, cal: list[CellRecord], n_states: int,
        tau_bounds_s: tuple[float, float] = TAU_BOUNDS_S, lag: bool = False,
        ramp: bool = False) -> np.ndarray:
    """Least-squares fit (several starts) of the scales and the states (τ within
    ``tau_bounds_s``) on the CAL records; with ``lag``/``ramp`` then (second stage, from that
    solution) of everything plus τ_lag and/or ρ_low, ρ_high."""
    from scipy.optimize import least_squares

    n_tables = 1 + params.n_rc
    tau_lo, tau_hi = math.log(tau_bounds_s[0]), math.log(tau_bounds_s[1])
    lo = [SCALE_BOUNDS[0]] * n_tables + [math.log(KAPPA_BOUNDS_H[0]), tau_lo] * n_states
    hi = [SCALE_BOUNDS[1]] * n_tables + [math.log(KAPPA_BOUNDS_H[1]), tau_hi] * n_states

    def solve(x0: list[float], with_lag: bool, with_ramp: bool) -> Any:
        lo_x = lo + [math.log(LAG_BOUNDS_S[0])] * with_lag + [math.log(RHO_BOUNDS[0])] * (
            2 * with_ramp)
        hi_x = hi + [math.log(LAG_BOUNDS_S[1])] * with_lag + [math.log(RHO_BOUNDS[1])] * (
            2 * with_ramp)

        def residual(x: np.ndarray) -> np.ndarray:
            scales, states = unpack(x, n_tables, n_states)
            lag_s, rho = unpack_effects(x, n_tables, n_states, with_lag, with_ramp)
            return np.concatenate([model_error_v(params, r, scales, states, lag_s, rho)
                                   for r in cal])

        x_start = np.clip(np.asarray(x0), np.asarray(lo_x) + 1e-9, np.asarray(hi_x) - 1e-9)
        return least_squares(residual, x_start, bounds=(lo_x, hi_x), diff_step=1e-3,
                             max_nfev=200)

    best: Any = None
    for kappa_h, tau_s in STARTS[: 1 if n_states == 0 else len(STARTS)]:
        x0 = [0.0] * n_tables
        for m in range(n_states):
            tau0 = min(max(math.log(tau_s * 10.0**m), tau_lo + 1e-6), tau_hi - 1e-6)
            x0 += [math.log(kappa_h / (1 + m)), tau0]
        sol = solve(x0, False, False)
        if best is None or sol.cost < best.cost:
            best = sol
    if lag or ramp:
        x0 = [float(v) for v in best.x] + [math.log(LAG_START_S)] * lag + [0.0, 0.0] * ramp
        best = solve(x0, lag, ramp)
    return np.asarray(best.x)


def rmse_mv(err_v: np.ndarray) -> float:
    """RMSE [mV]."""
    return 1e3 * float(np.sqrt(np.mean(err_v**2)))


def run(params_path: Path, temperature_c: float, cal_names: list[str], n_states: int,
        json_out: Path | None, tau_bounds_s: tuple[float, float] = TAU_BOUNDS_S,
        lag: bool = False, ramp: bool = False) -> int:
    """Fit, score every cycle, print the table (and write JSON); ``cal_names`` ["all"]: every
    cycle at the temperature."""
    params = load_cell_parameters(params_path)
    files, registry = drive_cycle_files(temperature_c)
    records = [load_record(f, registry) for f in files]
    order = {c: n for n, c in enumerate(PANASONIC_DRIVE_CYCLES)}
    records.sort(key=lambda r: order.get(drive_cycle_name(r.name), len(order)))
    names = [drive_cycle_name(r.name) for r in records]
    if not cal_names:
        raise InputError(f"--cal: no cycle given (expected 'all' or some of {names})")
    on_scored = cal_names == ["all"]
    if on_scored:
        cal_names = list(names)
    missing = sorted(set(cal_names) - set(names))
    if missing:
        raise InputError(f"--cal: no {temperature_c:g} °C cycle '{missing[0]}' "
                         f"(expected one of {names})")
    cal = [r for r, n in zip(records, names, strict=True) if n in cal_names]
    if not 0.0 < tau_bounds_s[0] < tau_bounds_s[1]:
        raise InputError(f"--tau-range: need 0 < LO < HI [s], got {tau_bounds_s}")
    x = fit(params, cal, n_states, tau_bounds_s, lag, ramp)
    n_tables = 1 + params.n_rc
    scales, states = unpack(x, n_tables, n_states)
    lag_s, rho = unpack_effects(x, n_tables, n_states, lag, ramp)
    zero = np.zeros(n_tables)
    before = [rmse_mv(model_error_v(params, r, zero, [])) for r in records]
    after = [rmse_mv(model_error_v(params, r, scales, states, lag_s, rho)) for r in records]
    cal_label = ("ALL cycles (fitted on the scored data: an upper bound)" if on_scored
                 else ", ".join(cal_names))
    extras = (" + a current lag" if lag else "") + (" + a charge ramp" if ramp else "")
    print(f"## {params_path.name} at {temperature_c:g} °C, refitted on {cal_label}: "
          f"{n_states} surface-concentration state(s) "
          f"(tau {tau_bounds_s[0]:g}–{tau_bounds_s[1]:g} s) "
          f"+ a scale on R0 and each RC branch{extras}\n")
    print("table scales (R0, R_1..R_n): " + ", ".join(f"{v:.3f}" for v in np.exp(scales)))
    for m, (kappa_h, tau_s) in enumerate(states):
        print(f"state {m + 1}: kappa = {kappa_h:.4g} h (surface-SoC drop per C-rate), "
              f"tau = {tau_s:.4g} s")
    if lag_s is not None:
        print(f"current lag: tau_lag = {lag_s:.4g} s")
    if rho is not None:
        print(f"charge ramp (knee SoC {RAMP_KNEE_SOC:g}): rho_low = {rho[0]:.4g}, "
              f"rho_high = {rho[1]:.4g}")
    print("\n| cycle | file RMSE mV | refitted RMSE mV |\n| --- | --- | --- |")
    for n, b, a in zip(names, before, after, strict=True):
        print(f"| {n}{' (CAL)' if n in cal_names else ''} | {b:.2f} | {a:.2f} |")
    print(f"| mean | {np.mean(before):.2f} | {np.mean(after):.2f} |")
    if json_out is not None:
        json_out.write_text(json.dumps({
            "params": str(params_path), "temperature_c": temperature_c, "cal": cal_names,
            "cal_is_scored_data": on_scored, "tau_lag_s": lag_s,
            "charge_ramp": None if rho is None else {
                "rho_low": rho[0], "rho_high": rho[1], "knee_soc": RAMP_KNEE_SOC},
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
    ap.add_argument("--cal", default="Cycle_1",
                    help="comma-separated fitting cycles, or 'all' (every cycle: scored data)")
    ap.add_argument("--states", type=int, default=1, choices=(0, 1, 2),
                    help="surface-concentration states (0: table scales only)")
    ap.add_argument("--tau-range", type=float, nargs=2, default=TAU_BOUNDS_S,
                    metavar=("LO", "HI"), help="bounds of every state's tau [s]")
    ap.add_argument("--lag", action="store_true",
                    help="fit a first-order lag tau_lag [s] of the model current")
    ap.add_argument("--charge-ramp", action="store_true",
                    help="fit the charge ramp rho_low, rho_high (R0 + charge-transfer branches)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)
    try:
        return run(args.params, args.temperature, [c for c in args.cal.split(",") if c],
                   args.states, args.json, tuple(args.tau_range), args.lag, args.charge_ramp)
    except (InputError, DataError) as exc:
        print(f"surface_concentration: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
