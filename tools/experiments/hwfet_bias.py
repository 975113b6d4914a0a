"""Fourth pass: two rejected ideas for the 25 °C low-SoC bias (docs/battery.md).

    python tools/experiments/hwfet_bias.py third-branch --columns all --out P.json
    powerctl validate battery --params P.json --drive-cycles \\
        --ekf-settings tools/experiments/ekf_slow600.toml --jobs 1 --json V.json
    python tools/experiments/hwfet_bias.py mid-trajectory --params P.json \\
        --ekf-settings tools/experiments/ekf_slow600.toml --cycle US06
    python tools/experiments/hwfet_bias.py third-branch --columns 25 --out P25.json  # likewise
    python tools/experiments/hwfet_bias.py bias-state --sigma-v 0.01 --temperature 25

``third-branch`` adds to the HPPC 2RC file a third RC branch sized from the 25 °C C/20
discharge (HPPC + C/20 only): in steady state at C/20 the terminal voltage is
OCV − I (R0 + R1 + R2 + R3), so R3(SoC) = (OCV(SoC) − V_C20,dis(SoC)) / I_C20 − (R0 + R1 + R2),
clipped at 1 µΩ (tables must be > 0), held at its SoC-0.05 value below 0.05 (the branch ends at
2.5 V); τ3 = 655 s (the 25 °C rest relaxation after the HPPC test's 0.3 C SoC steps). With
``--columns 25`` only the 25.8 °C column carries R3, with ``all`` every column. The printout
also gives the OCV slope and how far 0.5 % of SoC scale moves R3 (slope × 0.005 / I_C20). The
EKF settings file propagates the branch open loop (``slow_branch_tau_s`` 600 s < τ3).

``mid-trajectory`` prints validate's mid-record EKF run (20 points high) of one cycle at one
temperature: the SoC error at 25 checkpoints and the spans where |error| ≥ 2 points.

``bias-state`` runs validate's EKF protocol with the pulse-test 2RC file and one more EKF state: a
Gauss–Markov slow polarisation b (b ← e^(−Δt/τ) b + w, Var w = σ² (1 − e^(−2Δt/τ)), terminal
voltage − b), i.e. "what the tables miss, as coloured noise with the rests' time constant". Runs:
from sample 0, 20 points high (SoC RMSE from 120 s on), and mid-record, 20 points high and low
(convergence time; a run is missed when it is not inside 2 points for good within
``MISS_AFTER_S`` = 120 s; "never" when it does not settle at all).

Runs from the Python source (the EKF class is subclassed, which a compiled class forbids). Bad
input (no records, a non-positive τ, a missing folder) → one line on stderr, exit 2.
"""

from __future__ import annotations

import os

# SocEkf is subclassed below, which a compiled (native) class does not allow: run from source
os.environ["POWERCTL_PURE_PYTHON"] = "1"

import argparse
import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from controller.battery.ekf import EkfSettings, SocEkf  # noqa: E402
from controller.battery.params import CellParameters, load_cell_parameters  # noqa: E402
from controller.errors import DataError, InputError  # noqa: E402
from sim_harness.datasets.registry import (  # noqa: E402
    PANASONIC_DRIVE_CYCLES,
    drive_cycle_name,
)

PULSE_2RC = ROOT / "config" / "cells" / "panasonic_18650pf_2rc.json"
MISS_AFTER_S = 120.0  # the SoC target: inside 2 points for good within this long after the start


class BiasStateEkf(SocEkf):
    """``SocEkf`` (generic path) plus one Gauss–Markov voltage state b [V]."""

    def __init__(
        self, params: CellParameters, settings: EkfSettings, soc0: float, tau_s: float,
        sigma_v: float,
    ) -> None:
        if params.extensions is not None:
            raise DataError(f"cell parameters '{params.name}': the bias-state experiment takes "
                            "a file without extensions")
        self.tau_b_s = tau_s
        self.sigma_b_v = sigma_v
        self.b_v = 0.0
        self.full_p: list[list[float]] = []
        super().__init__(params, settings, soc0)

    def reset(self, soc0: float) -> None:
        """Base reset plus b = 0 with its stationary variance."""
        super().reset(soc0)
        n = self._n
        self.full_p = [[*row, 0.0] for row in self.p] + [[0.0] * (n + 1)]
        self.full_p[n][n] = self.sigma_b_v**2
        self.b_v = 0.0

    def step(
        self, current_a: float, voltage_v: float, temp_c: float, dt_s: float,
        voltage_valid: bool = True,
    ) -> None:
        """Predict and fuse as ``SocEkf._step_generic`` with the extra state."""
        x = self.x
        n = self._n
        m = n + 1
        soc = x[0]
        q_ah, _ = self._cap.lookup(temp_c)
        x[0] = soc - dt_s / (3600.0 * q_ah) * current_a
        f = [1.0] * m
        for k in range(n - 1):
            r, _ = self._r[k].lookup(soc, temp_c)
            tau, _ = self._tau[k].lookup(soc, temp_c)
            g = -dt_s / tau
            f[k + 1] = math.exp(g)
            x[k + 1] = f[k + 1] * x[k + 1] - r * math.expm1(g) * current_a
        a_b = math.exp(-dt_s / self.tau_b_s)
        f[n] = a_b
        self.b_v *= a_b
        p = self.full_p
        for i in range(m):
            for j in range(m):
                p[i][j] *= f[i] * f[j]
        p[0][0] += self._q_soc * dt_s
        for i in range(1, n):
            if not self._open_loop[i]:
                p[i][i] += self._q_rc * dt_s
        p[n][n] += self.sigma_b_v**2 * (1.0 - a_b * a_b)
        if not voltage_valid:
            return
        ocv, hs, r0, _ = self._measurement(x[0], current_a, temp_c)
        h = [hs] + [-1.0] * (m - 1)
        y = voltage_v - (ocv - r0 * current_a - sum(x[1:]) - self.b_v)
        ph = [sum(p[i][j] * h[j] for j in range(m)) for i in range(m)]
        s = sum(h[i] * ph[i] for i in range(m)) + self._r_meas
        for i in range(n):
            x[i] += ph[i] / s * y
        self.b_v += ph[n] / s * y
        for i in range(m):
            for j in range(m):
                p[i][j] -= ph[i] * ph[j] / s
        self.nis = y * y / s


def _positive(value: float, name: str) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise InputError(f"{name} must be a finite number > 0, got {value}")


def third_branch(columns: str, tau_s: float, out: Path) -> None:
    """Write the pulse-test 2RC file plus the C/20-sized third branch (module docstring)."""
    from sim_harness.datasets.loaders import load_record
    from sim_harness.datasets.registry import PANASONIC, load_registry
    from sim_harness.identify.ocv import ocv_from_slow_cycle

    _positive(tau_s, "--tau-s")
    if not out.parent.is_dir():
        raise InputError(f"--out: folder {out.parent} does not exist")
    params = load_cell_parameters(PULSE_2RC)
    data: dict[str, Any] = json.loads(PULSE_2RC.read_text(encoding="utf-8"))
    reg = load_registry()
    entry = reg.one(dataset=PANASONIC, test="c20_ocv_and_capacity", contains="C20")
    c20 = load_record(reg.path_of(entry), reg)
    curve = ocv_from_slow_cycle(c20)
    i_c20_a = float(np.mean(c20.current_a[c20.current_a > 0.01]))
    soc = np.asarray(data["r0_ohm"]["soc_grid"], dtype=float)
    temps = list(data["r0_ohm"]["temp_grid_c"])
    t25 = np.full(soc.size, 25.8)
    gap_v = params.ocv_v.evaluate(soc, t25) - np.interp(soc, curve.soc, curve.discharge_v)
    r_sum = params.r0_ohm.evaluate(soc, t25) + sum(r.evaluate(soc, t25) for r in params.r_rc_ohm)
    r3 = np.clip(gap_v / i_c20_a - r_sum, 1e-6, None)
    r3[soc < 0.05] = r3[np.argmin(np.abs(soc - 0.05))]
    slope = [params.ocv_v.value_slope(float(x), 25.8)[1] for x in soc]
    print("soc   OCV − V_C20 mV  R0+R1+R2 mΩ   R3 mΩ  dOCV/dSoC V  R3 per 0.5 % SoC mΩ")
    for s, g, rs, r, k in zip(soc, gap_v, r_sum, r3, slope, strict=True):
        print(f"{s:4.2f} {g * 1e3:14.1f} {rs * 1e3:12.1f} {r * 1e3:7.1f} {k:12.2f} "
              f"{k * 0.005 / i_c20_a * 1e3:19.0f}")
    values = [[float(r) if (columns == "all" or t == 25.8) else 1e-6 for t in temps] for r in r3]
    data["n_rc"] = 3
    data["name"] = f"experiment_third_branch_c20_{columns}"
    data["r_rc_ohm"].append({"soc_grid": soc.tolist(), "temp_grid_c": temps, "values": values})
    data["tau_rc_s"].append({"soc_grid": soc.tolist(), "temp_grid_c": temps,
                             "values": [[tau_s] * len(temps) for _ in soc]})
    data["provenance"]["experiment"] = {
        "tool": "tools/experiments/hwfet_bias.py third-branch",
        "formula": "R3 = (OCV - V_C20dis)/I_C20 - (R0+R1+R2) at 25.8 °C, clipped",
        "columns": columns, "tau3_s": tau_s, "i_c20_a": i_c20_a, "c20_file": entry.name,
        "c20_sha256": entry.sha256,
    }
    out.write_text(json.dumps(data, indent=1), encoding="utf-8")
    print(f"wrote {out} (I_C20 {i_c20_a:.4f} A, τ3 {tau_s:.0f} s, columns {columns})")


def _cycles(params: CellParameters, temperature_c: float,
            only: str | None = None) -> Iterator[tuple[str, Any, Any, Any, int]]:
    """(cycle name, record with the file's chain, reference SoC, limit mask, mid-record start)
    for every drive cycle ``validate battery`` runs at ``temperature_c`` (its selection and
    protocol: ``validation_drive_cycles``, ``open_loop``, ``mid_start_index``)."""
    from sim_harness.datasets.loaders import load_record
    from sim_harness.datasets.registry import load_registry, validation_drive_cycles
    from sim_harness.validate.runner import ValidationOptions, mid_start_index, open_loop

    opt = ValidationOptions()
    reg = load_registry()
    entries = [e for e in validation_drive_cycles(reg, [temperature_c])
               if only in (None, drive_cycle_name(e.name))]
    if not entries:
        what = f"cycle {only} " if only else ""
        raise DataError(f"no registered Panasonic drive {what}at {temperature_c:g} °C "
                        f"(expected one of the ambients 25, 10, 0, -10, -20)")
    for e in entries:
        run = open_loop(params, load_record(reg.path_of(e), reg), opt)
        yield (drive_cycle_name(e.name), run.record, run.soc_ref, run.mask,
               mid_start_index(run.record, run.mask, opt.load_current_a))


def mid_trajectory(params_path: Path, ekf_file: Path | None, temperature_c: float,
                   cycle: str) -> None:
    """Print validate's mid-record (+20 points) EKF SoC error of one cycle (module docstring)."""
    from sim_harness.validate.runner import ValidationOptions, run_ekf
    from sim_harness.validate.settings import make_settings

    params = load_cell_parameters(params_path)
    settings = make_settings(None if ekf_file is None else str(ekf_file), {})
    opt = ValidationOptions()
    for name, rec, soc_ref, mask, mid in _cycles(params, temperature_c, cycle):
        t = rec.time_s
        err = (run_ekf(params, settings, rec, mid, float(soc_ref[mid]) + opt.soc_offset)
               - soc_ref) * 100.0
        idx = np.flatnonzero(mask)
        idx = idx[idx >= mid]
        print(f"{name} at {temperature_c:g} °C: mid-record start at {t[mid] - t[0]:.0f} s "
              f"(reference SoC {soc_ref[mid]:.3f}), evaluated to {t[idx[-1]] - t[0]:.0f} s")
        print("  t s      SoC    error pts")
        for k in idx[:: max(1, idx.size // 25)]:
            print(f"  {t[k] - t[0]:6.0f}  {soc_ref[k]:.3f}  {err[k]:+7.2f}")
        out = idx[np.abs(err[idx]) >= opt.converge_threshold * 100.0]
        spans: list[list[float]] = []
        for k in out:
            if spans and t[k] - spans[-1][1] <= 30.0:
                spans[-1][1] = float(t[k])
            else:
                spans.append([float(t[k]), float(t[k])])
        for a, b in spans:
            sel = out[(t[out] >= a) & (t[out] <= b)]
            print(f"  |error| ≥ 2 points from {a - t[0]:.0f} to {b - t[0]:.0f} s (SoC "
                  f"{soc_ref[sel[0]]:.3f}–{soc_ref[sel[-1]]:.3f}, error {err[sel].min():+.2f}…"
                  f"{err[sel].max():+.2f})")


def bias_state(temperature_c: float, tau_s: float, sigma_v: float) -> None:
    """Validate's EKF protocol with ``BiasStateEkf`` on every drive cycle at one temperature."""
    from sim_harness.validate import metrics
    from sim_harness.validate.runner import ValidationOptions
    from sim_harness.validate.settings import make_settings

    _positive(tau_s, "--tau-s")
    if not (math.isfinite(sigma_v) and sigma_v >= 0.0):
        raise InputError(f"--sigma-v must be a finite number >= 0, got {sigma_v}")
    params = load_cell_parameters(PULSE_2RC)
    settings = make_settings(None, {})
    opt = ValidationOptions()
    starts: list[float] = []
    misses = never = 0
    for name, rec, soc_ref, mask, mid in _cycles(params, temperature_c):
        if not starts:
            print(f"bias state τ {tau_s:.0f} s, σ {sigma_v * 1e3:.1f} mV, {temperature_c:g} °C: "
                  "SoC RMSE pts (from 120 s) and mid-record convergence s (+20 / −20)")
        t = rec.time_s
        cells = []
        for start, sign in ((0, 1.0), (mid, 1.0), (mid, -1.0)):
            ekf = BiasStateEkf(params, settings, float(soc_ref[start]) + sign * opt.soc_offset,
                               tau_s, sigma_v)
            est = np.full(t.size, np.nan)
            prev = float(t[start])
            for k in range(start, t.size):
                ekf.step(float(rec.current_a[k]), float(rec.voltage_v[k]),
                         float(rec.temperature_c[k]), float(t[k]) - prev)
                prev = float(t[k])
                est[k] = ekf.soc
            err = est - soc_ref
            settled = mask & (t >= t[start] + opt.settle_s)
            settled[:start] = False
            if start == 0:
                rmse = metrics.soc_errors(err, settled)["rmse"]
                starts.append(rmse)
                cells.append(f"{rmse:5.2f}")
            else:
                conv = metrics.convergence_time(t, err, mask, start, opt.converge_threshold)
                misses += conv is None or conv > MISS_AFTER_S
                never += conv is None
                cells.append("never" if conv is None else f"{conv:5.0f}")
        print(f"  {name:8s} {'  '.join(cells)}")
    print(f"mean SoC RMSE (start +20) {np.mean(starts):.2f} pts; mid-record runs not converged "
          f"within {MISS_AFTER_S:.0f} s: {misses} of {2 * len(starts)} ({never} never)")


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring); bad input → one line on stderr, exit 2."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    sub = ap.add_subparsers(dest="cmd", required=True)
    tb = sub.add_parser("third-branch", help="write the 2RC file plus a C/20-sized 3rd RC")
    tb.add_argument("--columns", choices=("25", "all"), default="25")
    tb.add_argument("--tau-s", type=float, default=655.0)
    tb.add_argument("--out", type=Path, required=True)
    mt = sub.add_parser("mid-trajectory", help="validate's mid-record EKF error of one cycle")
    mt.add_argument("--params", type=Path, required=True)
    mt.add_argument("--ekf-settings", type=Path, default=None)
    mt.add_argument("--temperature", type=float, default=25.0)
    mt.add_argument("--cycle", choices=PANASONIC_DRIVE_CYCLES, required=True)
    bs = sub.add_parser("bias-state", help="validate's EKF runs with a Gauss–Markov bias state")
    bs.add_argument("--temperature", type=float, default=25.0)
    bs.add_argument("--tau-s", type=float, default=655.0)
    bs.add_argument("--sigma-v", type=float, default=0.01)
    args = ap.parse_args(argv)
    try:
        if args.cmd == "third-branch":
            third_branch(args.columns, args.tau_s, args.out)
        elif args.cmd == "mid-trajectory":
            mid_trajectory(args.params, args.ekf_settings, args.temperature, args.cycle)
        else:
            bias_state(args.temperature, args.tau_s, args.sigma_v)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
