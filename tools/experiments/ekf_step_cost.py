"""Cost of a cell file's extensions in the runtime SoC EKF (``SocEkf.step``), same process.

    .venv/bin/python tools/experiments/ekf_step_cost.py \\
        [--params config/cells/panasonic_18650pf_diagnosed.json] [--law-v V] [--steps 20000] \\
        [--runs 5]

Times ``SocEkf.step`` (compiled hot path when the build is current, else the Python source: the
first line says which) on a drive-like 0.1 s current profile, for the file as given and for the
same file with the charge-transfer law off (``ct_voltage_v`` = 0), interleaved run by run;
``--law-v V`` puts the law (V_ct = V at 25 °C, on R0 and the file's fast branches) on a file that
has none, e.g. the pulse-test 2RC file (its filter stays on the unrolled path, as without the law);
prints the best and median µs per step of each and their difference. Real timing on
a shared VM: compare the two columns of one run, not figures from different runs. Bad input
(missing file, no extensions) → one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from controller.battery.ekf import EkfSettings, SocEkf  # noqa: E402
from controller.battery.params import CellParameters, load_cell_parameters  # noqa: E402
from controller.errors import DataError, InputError  # noqa: E402

SETTINGS = EkfSettings(soc_process_noise=1e-5, rc_process_noise_v=1e-4, voltage_noise_v=0.005,
                       initial_soc_sigma=0.2, initial_rc_sigma_v=0.01)


def profile(steps: int) -> list[tuple[float, float, float]]:
    """(current [A], voltage [V], temperature [°C]) per 0.1 s step: pulses up to 4 C, regen."""
    out = []
    for k in range(steps):
        t = 0.1 * k
        i = 6.0 * math.sin(0.05 * t) + 4.0 * math.sin(0.7 * t) + 2.0
        out.append((i, 3.7 - 0.03 * i, 0.0 + 5.0 * math.sin(1e-3 * t)))
    return out


def time_steps(params: CellParameters, inputs: list[tuple[float, float, float]]) -> float:
    """µs per ``SocEkf.step`` over ``inputs``."""
    ekf = SocEkf(params, SETTINGS, 0.9)
    step = ekf.step
    t0 = time.perf_counter()
    for i, v, temp in inputs:
        step(i, v, temp, 0.1)
    return (time.perf_counter() - t0) / len(inputs) * 1e6


def run(params_path: Path, steps: int, runs: int, law_v: float | None = None) -> None:
    """Print the timing table."""
    from controller._compiled import compiled_modules
    from controller.battery.extensions import CellExtensions
    from sim_harness.diagnose.battery import fast_branches

    params = load_cell_parameters(params_path)
    if law_v is not None:
        base_ext = params.extensions or CellExtensions()
        try:
            params = replace(params, extensions=replace(
                base_ext, ct_voltage_v=law_v, ct_rc_branches=fast_branches(params)))
        except ValueError as exc:
            raise InputError(f"--law-v {law_v}: {exc}") from None
    ext = params.extensions
    if ext is None or ext.ct_voltage_v <= 0.0:
        raise DataError(f"{params_path}: no charge-transfer law (extensions.ct_voltage_v > 0 "
                        "expected, or give --law-v)")
    off = replace(params, extensions=replace(ext, ct_voltage_v=0.0, ct_rc_branches=0))
    inputs = profile(steps)
    on_us, off_us = [], []
    for _ in range(runs):
        on_us.append(time_steps(params, inputs))
        off_us.append(time_steps(off, inputs))
    where = ("compiled" if "controller.battery.ekf" in compiled_modules()
             else "Python source")
    print(f"SocEkf runs from: {where}")
    print(f"{params_path.name}: n_rc {params.n_rc}, V_ct {ext.ct_voltage_v:.3f} V on R0 and "
          f"{ext.ct_branches} RC branches; {steps} steps x {runs} runs")
    print("| law | best µs/step | median µs/step |")
    print("| --- | --- | --- |")
    print(f"| on | {min(on_us):.2f} | {statistics.median(on_us):.2f} |")
    print(f"| off | {min(off_us):.2f} | {statistics.median(off_us):.2f} |")
    print(f"difference (best): {min(on_us) - min(off_us):+.2f} µs/step")


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default=str(ROOT / "config" / "cells" /
                                            "panasonic_18650pf_diagnosed.json"))
    ap.add_argument("--law-v", type=float, default=None,
                    help="put the law (V_ct at 25 °C [V]) on a file that has none")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args(argv)
    try:
        if args.steps < 100 or args.runs < 1:
            raise InputError(f"--steps {args.steps} --runs {args.runs}: expected ≥ 100 and ≥ 1")
        run(Path(args.params), args.steps, args.runs, args.law_v)
    except (DataError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
