"""Error budget of a cell parameter file's open-loop voltage residual on measured records.

``powerctl diagnose battery --budget --params P --validate REC...`` (docs/diagnose.md): where in
each record the open-loop error of ``P`` comes from, as shares of its mean-square error and as the
RMSE that remains with a part removed.

Residual: exactly validate's open loop (``powerctl validate battery --params P --data REC``): the
parameter file's measurement chain applied as validate applies it, validate's reference SoC and
evaluation (limit) mask, ``controller.battery.ecm.simulate`` from the reference initial SoC, and
error e = model − measured [V]. Its RMSE over the mask is validate's ``voltage_rmse_mv``.

Sample classes (evaluated samples only, non-overlapping, assigned in this order):

* E  edge: the first two samples after a logged current step, i.e. sample k with
  |I_log[k] − I_log[k−1]| > ``edge_step_a`` and sample k+1 (logged current, before the chain);
* K  knee: the last ``knee_s`` seconds before the end of the mask (the cut-off);
* the rest R: per reference-SoC band (validate's ``SOC_BAND_EDGES``, bands (lo, hi]) the band mean
  b of e over R (b = 0 outside every band);
  B1 band-mean bias in SoC 0.3–0.15 (Σ b² over R in (0.15, 0.3]), B2 in the other bands;
* the fast remainder f = e − b on R, split by the current fed to the model (discharge positive,
  C = the file's capacity at the record's ambient):
  Fr rest |I| < 0.05 A; Fd1 discharge 0.05 A ≤ I ≤ 1 C; Fd2 1–2 C; Fd3 > 2 C;
  Fc charge I ≤ −0.05 A at SoC ≥ 0.15; Fcl charge at SoC < 0.15.

Share of a class = Σ(its part)² / Σ_mask e²; the shares sum to 100 % (the band mean makes the
cross term vanish). "SoC<0.1" is the share of the mean-square error of the evaluated samples at
reference SoC < 0.1 (overlaps the classes), "n SoC<0.1" their fraction of the evaluated samples.

RMSE [mV] left with a part removed (always over the whole mask): −E edges replaced by the linear
interpolation (in sample index) of the neighbouring non-edge evaluated error; −K knee samples
zeroed; −B1 / −B band means subtracted on R (0.3–0.15 only / every band); −Fc charge samples
(Fc and Fcl) replaced by their band mean; combinations apply these in the order written;
"SoC<0.1 zeroed" zeroes the evaluated samples at SoC < 0.1 (nothing else removed).

:func:`current_bins`: per record, the mean error e [mV] and the fraction of the evaluated samples
in each bin of the current fed to the model (``CURRENT_BINS``: charge I ≤ −0.05 A, rest
|I| < 0.05 A, then 0.05 A–1 C, 1–2 C, 2–4 C, > 4 C discharge) — a resistance that is wrong in
proportion to the current shows as a bin mean growing with the current.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from controller.battery.params import CellParameters
from controller.errors import DataError, InputError
from sim_harness.datasets.loaders import CellRecord
from sim_harness.datasets.registry import Registry, drive_cycle_name

REST_A = 0.05  # |I| below this is rest; charge is I ≤ −REST_A [A]
LOW_BAND = (0.15, 0.3)  # SoC band (lo, hi] of B1
CHARGE_LOW_SOC = 0.15  # Fcl: charge below this reference SoC
SOC_LOW = 0.1  # the "SoC < 0.1" column
#: table 3 bins of the model current in C (lo, hi]; charge and rest are the first two
CURRENT_BINS = (("charge", None, None), ("rest", None, None), ("0-1C", 0.0, 1.0),
                ("1-2C", 1.0, 2.0), ("2-4C", 2.0, 4.0), (">4C", 4.0, math.inf))
SHARE_KEYS = ("E", "K", "B1", "B2", "Fr", "Fd1", "Fd2", "Fd3", "Fc", "Fcl")
REMOVAL_KEYS = ("all", "-E", "-K", "-B1", "-B", "-Fc", "-E-K", "-E-K-B", "-E-K-B-Fc",
                "SoC<0.1 zeroed")


@dataclass(frozen=True)
class Classes:
    """Boolean sample masks of the classes (module docstring) and the band mean b [V]."""

    classes: dict[str, np.ndarray]  # SHARE_KEYS minus B1/B2 → mask (F* are subsets of rest)
    rest: np.ndarray  # evaluated, neither edge nor knee
    low_band: np.ndarray  # rest in the B1 band
    band_mean_v: np.ndarray  # b on rest, 0 elsewhere


@dataclass(frozen=True)
class Residual:
    """Validate's open-loop residual of one record (arrays per sample)."""

    cycle: str
    file: str
    time_s: np.ndarray
    current_a: np.ndarray  # as fed to the model (measurement chain applied), discharge positive
    logged_current_a: np.ndarray  # as logged
    soc: np.ndarray  # validate's reference SoC (fraction)
    mask: np.ndarray  # validate's evaluation mask
    err_v: np.ndarray  # model − measured [V]
    capacity_ah: float  # the file's capacity at the record's ambient


def classify(
    err_v: np.ndarray, mask: np.ndarray, time_s: np.ndarray, soc: np.ndarray,
    current_a: np.ndarray, logged_current_a: np.ndarray, capacity_ah: float, knee_s: float,
    edge_step_a: float,
) -> Classes:
    """Assign the evaluated samples to E, K, then band bias and the F current classes."""
    from sim_harness.validate.metrics import SOC_BAND_EDGES

    if not mask.any():
        raise DataError("no evaluated sample (the limit mask is empty)")
    step = np.zeros(mask.size, dtype=bool)
    step[1:] = np.abs(np.diff(logged_current_a)) > edge_step_a
    edge = step.copy()
    edge[1:] |= step[:-1]
    edge &= mask
    t_end = time_s[np.flatnonzero(mask)[-1]]
    knee = mask & ~edge & (time_s > t_end - knee_s)
    rest = mask & ~edge & ~knee
    band_mean = np.zeros(err_v.size)
    for hi, lo in pairwise(SOC_BAND_EDGES):
        sel = rest & (soc <= hi) & (soc > lo)
        if sel.any():
            band_mean[sel] = err_v[sel].mean()
    low_band = rest & (soc <= LOW_BAND[1]) & (soc > LOW_BAND[0])
    i = current_a
    c = capacity_ah
    charge = rest & (i <= -REST_A)
    classes = {
        "E": edge,
        "K": knee,
        "Fr": rest & (np.abs(i) < REST_A),
        "Fd1": rest & (i >= REST_A) & (i <= c),
        "Fd2": rest & (i > c) & (i <= 2.0 * c),
        "Fd3": rest & (i > 2.0 * c),
        "Fc": charge & (soc >= CHARGE_LOW_SOC),
        "Fcl": charge & (soc < CHARGE_LOW_SOC),
    }
    return Classes(classes=classes, rest=rest, low_band=low_band, band_mean_v=band_mean)


def shares(err_v: np.ndarray, mask: np.ndarray, cls: Classes) -> dict[str, float]:
    """Share (fraction) of Σ_mask e² per class of SHARE_KEYS; they sum to 1."""
    total = float(np.sum(err_v[mask] ** 2))
    if total == 0.0:
        raise DataError("the residual is zero on every evaluated sample: nothing to budget")
    b = cls.band_mean_v
    f = np.where(cls.rest, err_v - b, 0.0)
    out = {
        "E": float(np.sum(err_v[cls.classes["E"]] ** 2)) / total,
        "K": float(np.sum(err_v[cls.classes["K"]] ** 2)) / total,
        "B1": float(np.sum(b[cls.low_band] ** 2)) / total,
        "B2": float(np.sum(b[cls.rest & ~cls.low_band] ** 2)) / total,
    }
    for key in ("Fr", "Fd1", "Fd2", "Fd3", "Fc", "Fcl"):
        out[key] = float(np.sum(f[cls.classes[key]] ** 2)) / total
    return out


def rmse_mv(err_v: np.ndarray, mask: np.ndarray) -> float:
    """RMSE over the mask [mV]."""
    return float(np.sqrt(np.mean(err_v[mask] ** 2))) * 1e3


def removals(
    err_v: np.ndarray, mask: np.ndarray, soc: np.ndarray, cls: Classes
) -> dict[str, float]:
    """RMSE [mV] over the mask with parts removed, keys REMOVAL_KEYS (module docstring)."""
    edge = cls.classes["E"]
    knee = cls.classes["K"]
    charge = cls.classes["Fc"] | cls.classes["Fcl"]
    b = cls.band_mean_v
    idx = np.arange(err_v.size)
    keep = mask & ~edge
    no_e = err_v.copy()
    if edge.any() and keep.any():
        no_e[edge] = np.interp(idx[edge], idx[keep], err_v[keep])
    no_k = np.where(knee, 0.0, err_v)
    no_b1 = err_v - np.where(cls.low_band, b, 0.0)
    no_b = err_v - np.where(cls.rest, b, 0.0)
    no_fc = np.where(charge, b, err_v)
    no_ek = np.where(knee, 0.0, no_e)
    no_ekb = no_ek - np.where(cls.rest, b, 0.0)
    no_ekbfc = np.where(charge, 0.0, no_ekb)
    low = mask & (soc < SOC_LOW)
    arrays = (err_v, no_e, no_k, no_b1, no_b, no_fc, no_ek, no_ekb, no_ekbfc,
              np.where(low, 0.0, err_v))
    return {k: rmse_mv(a, mask) for k, a in zip(REMOVAL_KEYS, arrays, strict=True)}


def budget(res: Residual, knee_s: float, edge_step_a: float) -> dict[str, Any]:
    """Shares, removals, SoC < 0.1 figures and sample fractions of one record."""
    cls = classify(res.err_v, res.mask, res.time_s, res.soc, res.current_a,
                   res.logged_current_a, res.capacity_ah, knee_s, edge_step_a)
    n = int(res.mask.sum())
    low = res.mask & (res.soc < SOC_LOW)
    total = float(np.sum(res.err_v[res.mask] ** 2))
    return {
        "cycle": res.cycle,
        "file": res.file,
        "capacity_ah": res.capacity_ah,
        "n_evaluated": n,
        "share": shares(res.err_v, res.mask, cls),
        "rmse_removed_mv": removals(res.err_v, res.mask, res.soc, cls),
        "soc_lt_0.1_mse_share": float(np.sum(res.err_v[low] ** 2)) / total,
        "soc_lt_0.1_sample_fraction": int(low.sum()) / n,
        "sample_fraction": {k: int(m.sum()) / n for k, m in cls.classes.items()},
        "bias_0.3_0.15_mv": (float(np.mean(res.err_v[cls.low_band])) * 1e3
                             if cls.low_band.any() else None),
    }


def residual_of(params: CellParameters, record: CellRecord) -> Residual:
    """Validate's open-loop residual of ``record`` (``sim_harness.validate.runner.open_loop``);
    ``cycle`` is the Panasonic drive-cycle name in the file name, else the record's name."""
    from sim_harness.validate.runner import open_loop

    run = open_loop(params, record)
    rec = run.record
    return Residual(
        cycle=drive_cycle_name(rec.name), file=rec.source.name, time_s=rec.time_s,
        current_a=rec.current_a, logged_current_a=record.current_a, soc=run.soc_ref,
        mask=run.mask, err_v=run.error_v,
        capacity_ah=float(params.capacity_ah(rec.nominal_temperature_c)),
    )


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def current_bins(res: Residual) -> dict[str, tuple[float | None, float]]:
    """Bin → (mean error [mV] or None when empty, fraction of the evaluated samples)."""
    m = res.mask
    n = int(m.sum())
    i = res.current_a
    c = res.capacity_ah
    out: dict[str, tuple[float | None, float]] = {}
    for name, lo, hi in CURRENT_BINS:
        if name == "charge":
            sel = m & (i <= -REST_A)
        elif name == "rest":
            sel = m & (np.abs(i) < REST_A)
        else:
            assert lo is not None and hi is not None
            sel = m & (i >= REST_A) & (i > lo * c) & (i <= hi * c)
        k = int(sel.sum())
        out[name] = (float(np.mean(res.err_v[sel])) * 1e3 if k else None, k / n if n else 0.0)
    return out


def current_bin_table(cycles: list[str], bins: list[dict[str, tuple[float | None, float]]]) -> str:
    """Markdown table (3): mean error [mV] (sample share %) per current bin."""
    head = ["cycle", *(name for name, _, _ in CURRENT_BINS)]
    lines = [_row(head), _row(["---"] * len(head))]
    for cycle, b in zip(cycles, bins, strict=True):
        cells = [("–" if mean is None else f"{mean:.1f} ({frac * 100:.1f} %)")
                 for mean, frac in (b[name] for name, _, _ in CURRENT_BINS)]
        lines.append(_row([cycle, *cells]))
    return "\n".join(lines)


def share_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table (1): RMSE and the class shares of the mean-square error [%]."""
    head = ["cycle", "RMSE mV", *SHARE_KEYS, "sum", "SoC<0.1 (overlaps)", "n SoC<0.1"]
    lines = [_row(head), _row(["---"] * len(head))]
    for r in rows:
        sh = r["share"]
        lines.append(_row([r["cycle"], f"{r['rmse_removed_mv']['all']:.2f}",
                           *(f"{sh[k] * 100:.1f}" for k in SHARE_KEYS),
                           f"{sum(sh.values()) * 100:.1f}",
                           f"{r['soc_lt_0.1_mse_share'] * 100:.1f}",
                           f"{r['soc_lt_0.1_sample_fraction'] * 100:.1f}"]))
    mean = [f"{np.mean([r['share'][k] for r in rows]) * 100:.1f}" for k in SHARE_KEYS]
    lines.append(_row(["mean share", "", *mean, "", "", ""]))
    return "\n".join(lines)


def removal_table(rows: list[dict[str, Any]]) -> str:
    """Markdown table (2): RMSE [mV] left with parts removed, plus mean and max rows."""
    head = ["cycle", *REMOVAL_KEYS]
    lines = [_row(head), _row(["---"] * len(head))]
    for r in rows:
        lines.append(_row([r["cycle"], *(f"{r['rmse_removed_mv'][k]:.1f}" for k in REMOVAL_KEYS)]))
    for label, fn in (("mean", np.mean), ("max", np.max)):
        lines.append(_row([label, *(f"{fn([r['rmse_removed_mv'][k] for r in rows]):.1f}"
                                    for k in REMOVAL_KEYS)]))
    return "\n".join(lines)


def check_budget_options(knee_s: float, edge_step_a: float) -> None:
    """InputError (one line) unless the knee span [s] is finite ≥ 0 and the edge step [A] > 0."""
    if not (math.isfinite(knee_s) and knee_s >= 0.0):
        raise InputError(f"--knee-s must be a finite number of seconds >= 0, got {knee_s}")
    if not (math.isfinite(edge_step_a) and edge_step_a > 0.0):
        raise InputError(f"--edge-step-a must be a finite current step > 0 A, got {edge_step_a}")


def residuals(params: CellParameters, paths: Sequence[str | Path],
              registry: Registry | None) -> list[Residual]:
    """Validate's open-loop residual of every record in ``paths``, in the order given."""
    from sim_harness.datasets.loaders import load_record

    capacity_ah = float(params.capacity_ah.values.max())  # the most lenient unit check
    return [residual_of(params, load_record(p, registry, capacity_ah=capacity_ah))
            for p in paths]


def budget_report(params_name: str, res: Sequence[Residual], knee_s: float,
                  edge_step_a: float, with_current_bins: bool) -> tuple[str, dict[str, Any]]:
    """The Markdown tables (shares, removals, optionally current bins) and the JSON document."""
    check_budget_options(knee_s, edge_step_a)
    if not res:
        raise DataError("no record to budget")
    rows = [budget(r, knee_s, edge_step_a) for r in res]
    parts = [f"## {params_name}: share (%) of each record's mean-square open-loop error "
             f"(knee = last {knee_s:g} s, edge |ΔI| > {edge_step_a:g} A, "
             f"C = {rows[0]['capacity_ah']:.3f} Ah)\n", share_table(rows),
             "\n### RMSE (mV) that remains with parts removed\n", removal_table(rows)]
    doc: dict[str, Any] = {"params": params_name, "knee_s": knee_s, "edge_step_a": edge_step_a,
                           "cycles": rows}
    if with_current_bins:
        bins = [current_bins(r) for r in res]
        parts += ["\n### Mean error (mV) and sample share per bin of the model current\n",
                  current_bin_table([r.cycle for r in res], bins)]
        doc["current_bins"] = {r.file: {k: {"mean_error_mv": v[0], "sample_fraction": v[1]}
                                        for k, v in b.items()}
                               for r, b in zip(res, bins, strict=True)}
    return "\n".join(parts), doc
