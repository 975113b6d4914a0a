"""HPPC pulse extraction and per-SoC-level fits of R0 and the RC branches.

A pulse set is the group of constant-current discharge pulses (10 s at 0.5/1/2/4/6 C on the
Panasonic cell) taken at one SoC level; sets are separated by a discharge the file does not log
(the tester's Ah counter jumps). Each pulse is fitted together with its relaxation (the rest until
the next pulse) by ``scipy.optimize.least_squares(method="trf")`` with bounds:

    v(t) = V_base + [V_ecm(t) − OCV(s0)],   V_ecm = controller.battery.ecm.simulate(...)

i.e. the project's own cell model with constant R0, R_k, τ_k, started at rest at the set's SoC s0,
offset so that it starts from the measured rest voltage V_base (a free parameter per pulse).

Each pulse with current up to ``max_current_a`` is fitted on its own (R0, R_k, τ_k and its V_base);
the set's parameters are the mean over the accepted pulses (τ: geometric mean). Residuals are
divided by the pulse current (so a set's pulses weigh the same in ohms). The first loaded and the
first unloaded sample of each pulse are left out of the residual: current and voltage are not
always sampled at the same instant at a step (single-sample spikes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.battery.ecm import simulate
from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D
from sim_harness.datasets.loaders import CellRecord

#: Voltage at which the tester stops or limits a pulse; pulses that reach it are not fitted.
CUTOFF_MARGIN_V = 2.52


@dataclass(frozen=True)
class Pulse:
    """One discharge pulse and its relaxation window (indices into the record)."""

    set_index: int
    start: int  # first loaded sample
    stop: int  # first unloaded sample after the pulse
    window_start: int  # first baseline (rest) sample before the pulse
    window_stop: int  # one past the last relaxation sample
    current_a: float  # mean pulse current (discharge positive)
    duration_s: float
    discharged_ah_before: float
    temperature_c: float
    min_voltage_v: float

    def complete(self, min_duration_s: float = 9.0) -> bool:
        """Full-length pulse that stayed clear of the tester's voltage limit."""
        return self.duration_s >= min_duration_s and self.min_voltage_v > CUTOFF_MARGIN_V


@dataclass(frozen=True)
class PulseSet:
    """Pulses at one SoC level: ``rest_voltage_v`` is the relaxed voltage before the first pulse."""

    index: int
    pulses: tuple[Pulse, ...]
    discharged_ah_before: float
    rest_voltage_v: float
    temperature_c: float


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(padded)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def find_pulse_sets(
    record: CellRecord,
    min_current_a: float = 0.05,
    max_duration_s: float = 15.0,
    max_relax_s: float = 1200.0,
    baseline_s: float = 2.0,
    ah_jump: float = 0.005,
) -> list[PulseSet]:
    """Discharge pulses (≤ ``max_duration_s``) grouped into SoC-level sets by Ah-counter jumps."""
    if record.discharged_ah is None:
        raise ValueError("HPPC extraction needs the tester's Ah counter")
    t, i, v, ah = record.time_s, record.current_a, record.voltage_v, record.discharged_ah
    runs = [(a, b) for a, b in _runs(i > min_current_a) if t[b - 1] - t[a] <= max_duration_s]
    sets: list[PulseSet] = []
    current: list[Pulse] = []
    prev_stop = 0
    for k, (a, b) in enumerate(runs):
        # Baseline: rest samples just before the pulse with the same Ah count (after any jump).
        w0 = a
        while (
            w0 > prev_stop and t[a] - t[w0 - 1] <= baseline_s and abs(ah[w0 - 1] - ah[a - 1]) < 1e-4
        ):
            w0 -= 1
        nxt = runs[k + 1][0] if k + 1 < len(runs) else t.size
        w1 = b
        while w1 < nxt and t[w1] - t[b] <= max_relax_s and abs(ah[w1] - ah[b]) < 1e-3:
            w1 += 1
        jumped = current and abs(ah[a - 1] - ah[current[-1].stop]) > ah_jump
        if jumped:
            sets.append(_make_set(len(sets), current, v))
            current = []
        current.append(
            Pulse(
                set_index=len(sets),
                start=a,
                stop=b,
                window_start=w0,
                window_stop=w1,
                current_a=float(np.mean(i[a:b])),
                duration_s=float(t[b] - t[a]) if b < t.size else float(t[b - 1] - t[a]),
                discharged_ah_before=float(ah[max(a - 1, 0)]),
                temperature_c=float(np.mean(record.temperature_c[a:b])),
                min_voltage_v=float(np.min(v[a : b + 1])),
            )
        )
        prev_stop = b
    if current:
        sets.append(_make_set(len(sets), current, v))
    return sets


def _make_set(index: int, pulses: list[Pulse], v: np.ndarray) -> PulseSet:
    first = pulses[0]
    base = v[first.window_start : first.start]
    return PulseSet(
        index=index,
        pulses=tuple(pulses),
        discharged_ah_before=first.discharged_ah_before,
        rest_voltage_v=float(np.mean(base)) if base.size else float(v[first.start - 1]),
        temperature_c=float(np.mean([p.temperature_c for p in pulses])),
    )


@dataclass(frozen=True)
class PulseFit:
    """Fitted parameters of one SoC level at one temperature (cell level, SI units)."""

    soc: float
    temperature_c: float
    r0_ohm: float
    r_rc_ohm: tuple[float, ...]
    tau_rc_s: tuple[float, ...]
    rmse_v: float  # residual RMSE of the fitted windows (V)
    currents_a: tuple[float, ...]
    ok: bool
    reason: str = ""
    n_samples: int = 0
    extra: dict[str, float] = field(default_factory=dict)
    # Accepted single-pulse fits: (pulse start index, x = [R0, (R_k, log τ_k)..., V_base]).
    pulse_params: tuple[tuple[int, tuple[float, ...]], ...] = ()


#: Parameter bounds (R in Ω, τ in s); branch k's τ range keeps the branches ordered fast → slow.
R0_BOUNDS = (1e-4, 1.0)
R_BOUNDS = (1e-5, 2.0)
TAU_BOUNDS: tuple[tuple[float, float], ...] = ((0.1, 30.0), (30.0, 5000.0))
TAU_BOUNDS_1RC: tuple[tuple[float, float], ...] = ((0.1, 2000.0),)


@dataclass
class _Window:
    t: np.ndarray
    i: np.ndarray
    v: np.ndarray
    soc0: float
    ocv0: float
    weight: np.ndarray  # 1/|I_pulse| on used samples, 0 on the step-edge samples
    base0: float


def _window(record: CellRecord, p: Pulse, ocv_table: Table2D, capacity_ah: float) -> _Window:
    s = slice(p.window_start, p.window_stop)
    t = record.time_s[s]
    i = record.current_a[s]
    v = record.voltage_v[s]
    soc0 = 1.0 - p.discharged_ah_before / capacity_ah
    ocv0 = ocv_table(soc0, float(ocv_table.temp_grid_c[0]))
    w = np.full(t.size, 1.0 / max(abs(p.current_a), 1e-3))
    for edge in (p.start, p.stop):
        k = edge - p.window_start
        if 0 <= k < t.size:
            w[k] = 0.0
    n_base = p.start - p.window_start
    base0 = float(np.mean(v[:n_base])) if n_base > 0 else float(v[0] + p.current_a * 0.03)
    return _Window(t=t, i=i, v=v, soc0=soc0, ocv0=ocv0, weight=w, base0=base0)


def _constant_cell(
    ocv_table: Table2D, capacity_ah: float, n_rc: int, x: np.ndarray
) -> CellParameters:
    """A cell with constant R0, R_k, τ_k (from ``x``) on the given OCV, for one pulse fit."""

    def const(value: float) -> Table2D:
        return Table2D([0.5], ocv_table.temp_grid_c[:1], [[value]])

    return CellParameters(
        name="hppc-pulse-fit",
        chemistry="n/a",
        n_rc=n_rc,
        capacity_ah=Table1D(ocv_table.temp_grid_c[:1], [capacity_ah]),
        ocv_v=ocv_table,
        r0_ohm=const(float(x[0])),
        r_rc_ohm=tuple(const(float(x[1 + 2 * k])) for k in range(n_rc)),
        tau_rc_s=tuple(const(math.exp(float(x[2 + 2 * k]))) for k in range(n_rc)),
        voltage_min_v=1.0,
        voltage_max_v=5.0,
        max_discharge_current_a=1e3,
        max_charge_current_a=1e3,
        provenance={"source": "transient", "method": "HPPC pulse fit"},
    )


def _fit_windows(
    windows: list[_Window],
    ocv_table: Table2D,
    capacity_ah: float,
    n_rc: int,
    fixed_tau_s: Sequence[float] | None = None,
) -> tuple[np.ndarray, float, bool, str]:
    """Least-squares fit of shared R0, R_k, τ_k (+ one V_base per window): (x, rmse_v, ok, msg).

    With ``fixed_tau_s`` the time constants are held at those values (only R0, R_k fitted).
    """
    from scipy.optimize import least_squares

    tau_bounds = TAU_BOUNDS if n_rc == 2 else TAU_BOUNDS_1RC
    # x = [R0, (R_k, log τ_k)..., V_base per window]
    x0 = [0.03]
    lo = [R0_BOUNDS[0]]
    hi = [R0_BOUNDS[1]]
    for k in range(n_rc):
        tl, th = tau_bounds[k]
        if fixed_tau_s is not None:
            tl = th = float(fixed_tau_s[k])
        x0 += [0.01, math.log(math.sqrt(tl * th))]
        lo += [R_BOUNDS[0], math.log(tl) - (1e-9 if fixed_tau_s is not None else 0.0)]
        hi += [R_BOUNDS[1], math.log(th) + (1e-9 if fixed_tau_s is not None else 0.0)]
    for w in windows:
        x0.append(w.base0)
        lo.append(w.base0 - 0.05)
        hi.append(w.base0 + 0.05)
    temp_c = float(ocv_table.temp_grid_c[0])

    def residual(x: np.ndarray) -> np.ndarray:
        cell = _constant_cell(ocv_table, capacity_ah, n_rc, x)
        parts = []
        for j, w in enumerate(windows):
            sim = simulate(cell, w.t, w.i, temp_c, w.soc0).voltage_v
            model = x[1 + 2 * n_rc + j] + (sim - w.ocv0)
            parts.append((model - w.v) * w.weight)
        return np.concatenate(parts)

    sol = least_squares(residual, np.asarray(x0), bounds=(lo, hi), method="trf", x_scale="jac")
    scale = np.concatenate([w.weight for w in windows])
    used = scale > 0
    rmse = float(np.sqrt(np.mean((sol.fun[used] / scale[used]) ** 2)))  # undo the 1/I weights
    reasons = [] if sol.success else [f"least_squares: {sol.message}"]
    if sol.x[0] <= R0_BOUNDS[0] * 1.01:
        reasons.append("R0 at its lower bound")
    for k in range(n_rc if fixed_tau_s is None else 0):
        tau = math.exp(sol.x[2 + 2 * k])
        outer = tau_bounds[k][0] if k == 0 else tau_bounds[k][1]
        if abs(math.log(tau / outer)) < 0.01:
            reasons.append(f"tau{k + 1} at its outer bound ({tau:.3g} s)")
    return sol.x, rmse, not reasons, "; ".join(reasons)


def fit_pulse_set(
    record: CellRecord,
    pulse_set: PulseSet,
    ocv_table: Table2D,
    capacity_ah: float,
    n_rc: int,
    max_current_a: float,
    max_rmse_v: float = 0.015,
    fixed_tau_s: Sequence[float] | None = None,
) -> PulseFit:
    """R0, R_k, τ_k of one SoC level: mean of the single-pulse fits that pass the checks.

    Every complete pulse with current ≤ ``max_current_a`` is fitted on its own (the cell's
    resistance falls with current, strongly below 0 °C, so one shared fit over 0.5–6 C does not
    fit any pulse well); a pulse fit is rejected when the fit fails, R0 or a τ sits on its outer
    bound, or the residual RMSE exceeds ``max_rmse_v``.
    """
    soc = 1.0 - pulse_set.discharged_ah_before / capacity_ah
    pulses = [p for p in pulse_set.pulses if p.complete() and p.current_a <= max_current_a]
    if not pulses:
        return PulseFit(
            soc,
            pulse_set.temperature_c,
            math.nan,
            (),
            (),
            math.nan,
            (),
            False,
            "no complete pulse below the current limit",
        )
    accepted: list[tuple[np.ndarray, float, float]] = []
    starts: list[int] = []
    reasons = []
    n_samples = 0
    for p in pulses:
        window = _window(record, p, ocv_table, capacity_ah)
        x, rmse, ok, msg = _fit_windows([window], ocv_table, capacity_ah, n_rc, fixed_tau_s)
        if ok and rmse > max_rmse_v:
            ok, msg = False, f"residual RMSE {rmse * 1e3:.1f} mV > {max_rmse_v * 1e3:.0f} mV"
        if ok:
            accepted.append((x, rmse, p.current_a))
            starts.append(p.start)
            n_samples += int(np.count_nonzero(window.weight))
        else:
            reasons.append(f"{p.current_a:.2f} A pulse: {msg}")
    if not accepted:
        return PulseFit(
            soc,
            pulse_set.temperature_c,
            math.nan,
            (),
            (),
            math.nan,
            tuple(p.current_a for p in pulses),
            False,
            "; ".join(reasons),
        )
    xs = np.array([a[0][: 1 + 2 * n_rc] for a in accepted])
    mean = xs.mean(axis=0)
    return PulseFit(
        soc=soc,
        temperature_c=pulse_set.temperature_c,
        r0_ohm=float(mean[0]),
        r_rc_ohm=tuple(float(mean[1 + 2 * k]) for k in range(n_rc)),
        tau_rc_s=tuple(float(np.exp(np.mean(xs[:, 2 + 2 * k]))) for k in range(n_rc)),
        rmse_v=float(np.sqrt(np.mean([a[1] ** 2 for a in accepted]))),
        currents_a=tuple(a[2] for a in accepted),
        ok=True,
        reason="; ".join(reasons),
        n_samples=n_samples,
        extra={
            "r_total_10s_spread": float(np.ptp(xs[:, 0] + xs[:, 1 : 1 + 2 * n_rc : 2].sum(axis=1))),
        },
        pulse_params=tuple(
            (k, tuple(float(v) for v in a[0])) for k, a in zip(starts, accepted, strict=True)
        ),
    )


def fit_hppc(
    record: CellRecord,
    ocv_table: Table2D,
    capacity_ah: float,
    n_rc: int,
    max_current_a: float,
    sets: Sequence[PulseSet] | None = None,
    tau_per_temperature: bool = True,
) -> list[PulseFit]:
    """Fit every pulse set of an HPPC record (see :func:`fit_pulse_set`).

    ``ocv_table`` is the OCV at this record's temperature (one temperature column). With
    ``tau_per_temperature`` a second pass holds each τ_k at the geometric median over the SoC
    levels of the first pass and refits R0, R_k: a 10 s pulse hardly separates a slow branch's R
    from its τ (the relaxation fixes about R/τ), and free per-level τ gives outliers in R.
    """
    chosen = find_pulse_sets(record) if sets is None else sets
    fits = [fit_pulse_set(record, s, ocv_table, capacity_ah, n_rc, max_current_a) for s in chosen]
    if not tau_per_temperature:
        return fits
    ok = [f for f in fits if f.ok]
    if not ok:
        return fits
    tau = tuple(
        float(np.exp(np.median([math.log(f.tau_rc_s[k]) for f in ok]))) for k in range(n_rc)
    )
    return [
        fit_pulse_set(record, s, ocv_table, capacity_ah, n_rc, max_current_a, fixed_tau_s=tau)
        for s in chosen
    ]
