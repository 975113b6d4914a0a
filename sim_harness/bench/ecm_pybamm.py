"""Our ECM simulation against PyBaMM's Thevenin equivalent-circuit model, same profile and tables.

Profile: one hour of a seeded drive-like cell current at 10 Hz (``sim_harness.bench.battery_models.
drive_profile``: −1C…+3C holds of 0.5–20 s), constant cell temperature 25 °C, SoC₀ = 0.9.

Mapping of our cell file onto ``pybamm.equivalent_circuit.Thevenin`` (1 RC element):

- ``Open-circuit voltage [V]`` (SoC): our OCV table at 25 °C, linear interpolant over our SoC grid;
- ``R0 [Ohm]`` and ``R1 [Ohm]`` (T [°C], I, SoC): linear interpolants over our (SoC, T) grids —
  independent of current, like ours;
- ``C1 [F]`` = τ₁(SoC, T) / R1(SoC, T), both our tables interpolated (not a table of the ratio);
- ``Cell capacity [A.h]``: our Q(25 °C); ``Initial SoC`` 0.9; no entropic term;
- isothermal: a cell thermal mass of 10¹² J/K keeps the cell at 25 °C (ours is told 25 °C);
- cut-offs widened (2.0 / 4.5 V) so no event ends the run; PyBaMM's sign is discharge positive too.

The applied current is a linear interpolant of the 10 Hz samples (PyBaMM's usual drive-cycle input);
ours holds each sample over the interval before it (zero-order hold). The difference of the two
inputs over each 0.1 s change is part of the voltage cross-check (tenths of a mV).

Timing: ours = one ``controller.battery.ecm.simulate`` call on the record; PyBaMM = one
``Simulation.solve`` of the already built model (its default solver; the model build, discretisation
and solver set-up are timed apart as ``pybamm_setup_s``). ``ecm_over_pybamm`` = ours / PyBaMM's
solve time, one value per run (< 1: ours is faster).

PyBaMM is installed only in the benchmark venv (``.venv-bench``); ``run_ecm_vs_pybamm`` runs there
in a subprocess when this interpreter cannot import it, and gives ``None`` with a reason when
neither can. ``python -m sim_harness.bench.ecm_pybamm --runs N`` prints the JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.battery.params import CellParameters, load_cell_parameters
from sim_harness.bench.machine import versions
from sim_harness.bench.stats import summarize_runs

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CELL = REPO / "config" / "cells" / "molicel_p50b.json"
#: The benchmark interpreter that has PyBaMM (never the project's .venv).
BENCH_PYTHON = REPO / ".venv-bench" / "bin" / "python"
PROFILE_S = 3600.0
SAMPLE_S = 0.1
TEMP_C = 25.0
SOC0 = 0.9


def profile(cell: CellParameters, duration_s: float = PROFILE_S, dt_s: float = SAMPLE_S
            ) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and cell current [A, discharge +] of the seeded drive-like profile."""
    from sim_harness.bench.battery_models import drive_profile

    n = round(duration_s / dt_s) + 1
    current, _, time_s = drive_profile(cell, n, dt_s, seed=0)
    return np.asarray(time_s, dtype=np.float64), np.asarray(current, dtype=np.float64)


def _pybamm_parameters(pybamm: Any, cell: CellParameters, time_s: np.ndarray,
                       current_a: np.ndarray) -> Any:
    """PyBaMM parameter values carrying our tables (see the module docstring)."""
    if cell.n_rc != 1:
        raise ValueError(f"the PyBaMM comparison maps a 1RC cell, this one has {cell.n_rc} RC")
    ocv_t = cell.ocv_v
    soc_ocv = np.asarray(ocv_t.soc_grid, dtype=np.float64)
    ocv_col = int(np.argmin(np.abs(np.asarray(ocv_t.temp_grid_c) - TEMP_C)))
    ocv_values = np.asarray(ocv_t.values, dtype=np.float64)[:, ocv_col]

    def grid_2d(table: Any) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
        soc = np.asarray(table.soc_grid, dtype=np.float64)
        temp = np.asarray(table.temp_grid_c, dtype=np.float64)
        values = np.asarray(table.values, dtype=np.float64)  # rows: SoC, columns: T
        if temp.size == 1:  # no temperature dependence: two equal columns for a 2-D grid
            temp = np.array([temp[0] - 1.0, temp[0] + 1.0])
            values = np.repeat(values.reshape(-1, 1), 2, axis=1)
        if soc.size == 1:
            soc = np.array([0.0, 1.0])
            values = np.repeat(values.reshape(1, -1), 2, axis=0)
        return (temp, soc), values.T  # PyBaMM: axes (T, SoC), values indexed [T, SoC]

    def interpolant(name: str, table: Any, t_cell: Any, soc: Any) -> Any:
        axes, values = grid_2d(table)
        return pybamm.Interpolant(axes, values, [t_cell, soc], name=name)

    def ocv(soc: Any) -> Any:
        return pybamm.Interpolant(soc_ocv, ocv_values, soc, name="ocv")

    def r0(t_cell: Any, current: Any, soc: Any) -> Any:
        return interpolant("r0", cell.r0_ohm, t_cell, soc)

    def r1(t_cell: Any, current: Any, soc: Any) -> Any:
        return interpolant("r1", cell.r_rc_ohm[0], t_cell, soc)

    def c1(t_cell: Any, current: Any, soc: Any) -> Any:
        return interpolant("tau1", cell.tau_rc_s[0], t_cell, soc) / \
            interpolant("r1c", cell.r_rc_ohm[0], t_cell, soc)

    def du_dt(ocv_v: Any, t_cell: Any) -> Any:
        return pybamm.Scalar(0.0)

    current_fn = pybamm.Interpolant(time_s, current_a, pybamm.t, name="current")
    q_ah = cell.capacity_ah(TEMP_C)
    return pybamm.ParameterValues({
        "chemistry": "ecm",
        "Initial SoC": SOC0,
        "Initial temperature [K]": TEMP_C + 273.15,
        "Ambient temperature [K]": TEMP_C + 273.15,
        "Cell capacity [A.h]": q_ah,
        "Nominal cell capacity [A.h]": q_ah,
        "Current function [A]": current_fn,
        "Upper voltage cut-off [V]": 4.5,
        "Lower voltage cut-off [V]": 2.0,
        "Cell thermal mass [J/K]": 1e12,
        "Cell-jig heat transfer coefficient [W/K]": 1e-9,
        "Jig thermal mass [J/K]": 1e12,
        "Jig-air heat transfer coefficient [W/K]": 1e-9,
        "Open-circuit voltage [V]": ocv,
        "R0 [Ohm]": r0,
        "Element-1 initial overpotential [V]": 0.0,
        "R1 [Ohm]": r1,
        "C1 [F]": c1,
        "Entropic change [V/K]": du_dt,
        "RCR lookup limit [A]": 1e4,
    })


def compare(cell_file: str | Path = DEFAULT_CELL, runs: int = 3,
            duration_s: float = PROFILE_S) -> dict[str, Any]:
    """Time both models on the same profile (``runs`` times) and compare their voltages."""
    import pybamm

    from controller.battery.ecm import simulate

    cell = load_cell_parameters(cell_file)
    if cell.extensions is not None:  # PyBaMM's Thevenin has none of them: compare the core
        cell = dataclasses.replace(cell, extensions=None)
    time_s, current_a = profile(cell, duration_s)
    temp = np.full(time_s.shape, TEMP_C)
    t0 = time.perf_counter()
    model = pybamm.equivalent_circuit.Thevenin()
    values = _pybamm_parameters(pybamm, cell, time_s, current_a)
    sim = pybamm.Simulation(model, parameter_values=values)
    sim.build()
    setup_s = time.perf_counter() - t0
    ours_s: list[float] = []
    theirs_s: list[float] = []
    ratios: list[float] = []
    ours = None
    solution = None
    was = gc.isenabled()
    try:
        for _ in range(runs):
            gc.collect()
            gc.disable()
            a = time.perf_counter()
            ours = simulate(cell, time_s, current_a, temp, SOC0)
            b = time.perf_counter()
            solution = sim.solve(t_eval=[float(time_s[0]), float(time_s[-1])], t_interp=time_s)
            c = time.perf_counter()
            if was:
                gc.enable()
            ours_s.append(b - a)
            theirs_s.append(c - b)
            ratios.append((b - a) / (c - b))
    finally:
        if was:
            gc.enable()
    assert ours is not None and solution is not None
    v_theirs = np.asarray(solution["Voltage [V]"](time_s), dtype=np.float64)
    soc_theirs = np.asarray(solution["SoC"](time_s), dtype=np.float64)
    diff_mv = (ours.voltage_v - v_theirs) * 1e3
    return {
        "ecm_over_pybamm": summarize_runs(ratios),
        "ours_s": summarize_runs(ours_s),
        "pybamm_solve_s": summarize_runs(theirs_s),
        "pybamm_setup_s": setup_s,
        "ecm_over_pybamm_including_setup": (sum(ours_s) / runs) / (setup_s + theirs_s[0]),
        "voltage_rms_diff_mv": float(math.sqrt(float(np.mean(diff_mv**2)))),
        "voltage_max_abs_diff_mv": float(np.max(np.abs(diff_mv))),
        "final_soc_diff": float(ours.soc[-1] - soc_theirs[-1]),
        "samples": int(time_s.size),
        "profile": f"{duration_s:.0f} s at {1 / SAMPLE_S:.0f} Hz, seeded drive-like cell current,"
                   f" {TEMP_C:.0f} °C, SoC0 {SOC0}",
        "soc_range": [float(ours.soc.min()), float(ours.soc.max())],
        "cell": cell.name,
        "solver": type(sim.solver).__name__,
        "pybamm": pybamm.__version__,
        "bench_venv_versions": versions(),
        "python": sys.executable,
        "runs": runs,
    }


def run_ecm_vs_pybamm(cell_file: str | Path = DEFAULT_CELL, runs: int = 3,
                      duration_s: float = PROFILE_S, bench_python: str | Path | None = None,
                      timeout_s: float = 1800.0) -> tuple[dict[str, Any] | None, str | None]:
    """(figures, None), or (None, reason) when PyBaMM is not available anywhere.

    Uses this interpreter when it imports PyBaMM, else ``bench_python`` (default: the repo's
    ``.venv-bench``) in a subprocess.
    """
    try:
        import pybamm  # noqa: F401
    except ImportError:
        pass
    else:
        return compare(cell_file, runs, duration_s), None
    py = Path(bench_python) if bench_python else BENCH_PYTHON
    if not py.is_file():
        return None, (f"pybamm is not importable in {sys.executable} and there is no benchmark"
                      f" venv at {py} (create it: python3 -m venv .venv-bench &&"
                      " .venv-bench/bin/pip install -e . pybamm)")
    cmd = [str(py), "-m", "sim_harness.bench.ecm_pybamm", "--cell", str(cell_file),
           "--runs", str(runs), "--duration", str(duration_s)]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env,
                              cwd=str(REPO), check=False)
    except subprocess.TimeoutExpired:
        return None, f"{py}: the PyBaMM comparison did not finish within {timeout_s:.0f} s"
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return None, f"{py} -m sim_harness.bench.ecm_pybamm failed: {last}"
    try:
        return json.loads(proc.stdout.strip().splitlines()[-1]), None
    except (json.JSONDecodeError, IndexError):
        return None, f"{py}: unreadable output from the PyBaMM comparison"


def main(argv: list[str] | None = None) -> int:
    """Print the comparison as one JSON line (in an interpreter that has PyBaMM)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--cell", default=str(DEFAULT_CELL), help="cell parameter file (JSON)")
    p.add_argument("--runs", type=int, default=3, help="repeated runs")
    p.add_argument("--duration", type=float, default=PROFILE_S, help="profile length [s]")
    args = p.parse_args(argv)
    try:
        import pybamm  # noqa: F401
    except ImportError:
        print(f"pybamm is not importable in {sys.executable}", file=sys.stderr)
        return 2
    print(json.dumps(compare(args.cell, args.runs, args.duration)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
