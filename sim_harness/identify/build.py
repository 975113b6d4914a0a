"""Assemble a Panasonic 18650PF parameter set from the C/20 OCV test and the HPPC tests only.

Pipeline (nothing from a drive cycle is used):
1. OCV25(SoC) from the 25 °C C/20 discharge + charge (:mod:`sim_harness.identify.ocv`).
2. Per HPPC temperature: capacity Q_T and relaxed-voltage offsets from the rests before the pulse
   sets (:mod:`sim_harness.identify.rests`); the OCV column at T is OCV25(SoC) + δ_T(SoC), δ_T the
   offsets interpolated linearly in SoC (``ocv_mode="rests"``) or 0 (``ocv_mode="c20"``).
3. Per pulse set: R0, R_k, τ_k from the pulses up to ``max_pulse_c_rate`` and their relaxations
   (:mod:`sim_harness.identify.hppc`), τ_k then held per temperature; sets without an accepted
   pulse are replaced by interpolation in SoC.
3b. The tester's current-to-voltage sampling skew from the pulse edges left out in step 3
   (:mod:`sim_harness.identify.skew`, always with the 2RC pulse fits), stored as
   ``provenance.measurement_chain`` for validation on this data set's records.
4. Tables on a common SoC grid × the HPPC tests' mean cell temperatures.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from controller.battery.params import CellParameters
from controller.battery.tables import Table1D, Table2D
from controller.errors import DataError
from sim_harness.datasets.loaders import CellRecord, load_record
from sim_harness.datasets.registry import PANASONIC, DatasetFile, Registry
from sim_harness.identify.hppc import PulseFit, find_pulse_sets, fit_hppc
from sim_harness.identify.ocv import OcvCurve, ocv_from_slow_cycle
from sim_harness.identify.rests import RestFit, fit_rests
from sim_harness.identify.skew import EdgeWindow, edge_windows, fit_current_delay
from sim_harness.progress import note, track

#: Pulse model (RC branches) with which the tester's current-to-voltage skew is identified.
DELAY_MODEL_N_RC = 2

#: SoC levels of the Panasonic HPPC design (fractions) used as the R/τ table grid.
HPPC_SOC_GRID = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)


@dataclass(frozen=True)
class CellRatings:
    """Datasheet facts that are not fitted (cell level)."""

    name: str
    chemistry: str
    nominal_capacity_ah: float
    nominal_voltage_v: float
    voltage_min_v: float
    voltage_max_v: float
    max_discharge_current_a: float
    max_charge_current_a: float
    source: str


PANASONIC_18650PF = CellRatings(
    name="panasonic_18650pf",
    chemistry="NCA/graphite (Panasonic NCR18650PF)",
    nominal_capacity_ah=2.9,
    nominal_voltage_v=3.6,
    voltage_min_v=2.5,
    voltage_max_v=4.2,
    max_discharge_current_a=10.0,
    max_charge_current_a=1.375,
    source=(
        "Panasonic NCR18650PF datasheet: 2.9 Ah, 3.6 V nominal, 2.5-4.2 V, 10 A max continuous "
        "discharge, 1.375 A standard charge; test data: Kollmeyer (2018) Panasonic 18650PF Li-ion "
        "Battery Data, Mendeley Data V1, doi:10.17632/wykht8y7tg.1"
    ),
)


@dataclass(frozen=True)
class HppcFitOptions:
    """Choices of the HPPC route (all recorded in the provenance)."""

    n_rc: int = 2
    max_pulse_c_rate: float = 6.0  # pulses up to this rate are fitted and averaged per set
    ocv_mode: str = "rests"  # "rests": OCV per temperature follows the relaxed HPPC voltages
    tau_per_temperature: bool = True  # second pass with τ_k fixed per temperature
    temperatures_c: tuple[float, ...] | None = None  # ambient temperatures to use (None: all)
    fit_current_delay: bool = True  # tester's current-to-voltage skew from the pulse edges


@dataclass(frozen=True)
class TemperatureFit:
    """Everything identified at one HPPC temperature."""

    ambient_c: float
    temperature_c: float  # mean cell temperature over the pulses (table grid point)
    rests: RestFit
    pulses: tuple[PulseFit, ...]
    record: CellRecord
    edges: tuple[EdgeWindow, ...] = ()  # accepted pulses for the sampling-skew fit


def _load_verified(registry: Registry, entry: DatasetFile) -> CellRecord:
    path = registry.verify(entry)
    return load_record(path, registry)


def panasonic_inputs(registry: Registry) -> tuple[DatasetFile, list[DatasetFile]]:
    """The C/20 OCV file and the HPPC files (one per ambient temperature) of the registry."""
    c20 = registry.one(dataset=PANASONIC, test="c20_ocv_and_capacity", contains="C20")
    hppc = [f for f in registry.select(dataset=PANASONIC, test="hppc") if "HPPC" in f.name.upper()]
    if not hppc:
        raise DataError(f"no HPPC files registered under {registry.root / PANASONIC}")
    return c20, sorted(hppc, key=lambda f: f.ambient_c)


def _ocv_column(ocv25: OcvCurve, rests: RestFit, mode: str) -> np.ndarray:
    if mode == "c20":
        return ocv25.ocv_v.copy()
    if mode != "rests":
        raise ValueError(f"ocv_mode must be 'rests' or 'c20', got {mode!r}")
    order = np.argsort(rests.soc)
    delta = np.interp(ocv25.soc, rests.soc[order], rests.offset_v[order])
    column = ocv25.ocv_v + delta
    # A table OCV must not decrease with SoC: keep the C/20 slope where offsets would fold it.
    return np.maximum.accumulate(column)


def _table_column(fits: list[PulseFit], value: Any, grid: np.ndarray) -> np.ndarray:
    ok = sorted((f for f in fits if f.ok), key=lambda f: f.soc)
    soc = np.array([f.soc for f in ok])
    vals = np.array([value(f) for f in ok])
    return np.interp(grid, soc, vals)


def fit_temperature(
    registry: Registry,
    entry: DatasetFile,
    ocv25: OcvCurve,
    ratings: CellRatings,
    options: HppcFitOptions,
) -> tuple[TemperatureFit, np.ndarray]:
    """Rests + pulse fits for one HPPC file; also returns its OCV column on ``ocv25.soc``."""
    record = _load_verified(registry, entry)
    sets = find_pulse_sets(record)
    rests = fit_rests(sets, ocv25, entry.ambient_c, ratings.nominal_capacity_ah)
    column = _ocv_column(ocv25, rests, options.ocv_mode)
    temps = [p.temperature_c for s in sets for p in s.pulses]
    temperature_c = round(float(np.mean(temps)), 1)
    ocv_table = Table2D(ocv25.soc, [temperature_c], column.reshape(-1, 1))
    max_current = options.max_pulse_c_rate * ratings.nominal_capacity_ah * 1.05
    fits = fit_hppc(
        record,
        ocv_table,
        rests.capacity_ah,
        options.n_rc,
        max_current,
        sets,
        tau_per_temperature=options.tau_per_temperature,
    )
    if sum(f.ok for f in fits) < 3:
        bad = "; ".join(f"SoC {f.soc:.2f}: {f.reason}" for f in fits if not f.ok)
        raise DataError(f"{record.source}: fewer than 3 pulse sets passed the checks ({bad})")
    edges: tuple[EdgeWindow, ...] = ()
    if options.fit_current_delay:
        # The skew is a property of the tester, not of the model: it is always identified with
        # the two-branch pulse fits (with one branch, R0 absorbs the first 0.1 s and the edge
        # residual, 2.5x larger, pulls the delay to ~60 ms).
        delay_fits = fits
        if options.n_rc != DELAY_MODEL_N_RC:
            delay_fits = fit_hppc(
                record,
                ocv_table,
                rests.capacity_ah,
                DELAY_MODEL_N_RC,
                max_current,
                sets,
                tau_per_temperature=options.tau_per_temperature,
            )
        edges = tuple(edge_windows(record, sets, delay_fits, ocv_table, rests.capacity_ah))
    fit = TemperatureFit(entry.ambient_c, temperature_c, rests, tuple(fits), record, edges)
    return fit, column


def build_parameters(
    ocv25: OcvCurve,
    fits: list[TemperatureFit],
    columns: list[np.ndarray],
    ratings: CellRatings,
    options: HppcFitOptions,
    provenance: dict[str, Any],
) -> CellParameters:
    """Tables over SoC × temperature from the per-temperature fits."""
    order = np.argsort([f.temperature_c for f in fits])
    fits = [fits[k] for k in order]
    columns = [columns[k] for k in order]
    temps = [f.temperature_c for f in fits]
    grid = np.asarray(HPPC_SOC_GRID)

    def table(value: Any) -> Table2D:
        cols = [_table_column(list(f.pulses), value, grid) for f in fits]
        return Table2D(grid, temps, np.column_stack(cols))

    n_rc = options.n_rc
    return CellParameters(
        name=f"{ratings.name}_{n_rc}rc",
        chemistry=ratings.chemistry,
        n_rc=n_rc,
        capacity_ah=Table1D(temps, [f.rests.capacity_ah for f in fits]),
        ocv_v=Table2D(ocv25.soc, temps, np.column_stack(columns)),
        r0_ohm=table(lambda f: f.r0_ohm),
        r_rc_ohm=tuple(table(lambda f, k=k: f.r_rc_ohm[k]) for k in range(n_rc)),
        tau_rc_s=tuple(table(lambda f, k=k: f.tau_rc_s[k]) for k in range(n_rc)),
        voltage_min_v=ratings.voltage_min_v,
        voltage_max_v=ratings.voltage_max_v,
        max_discharge_current_a=ratings.max_discharge_current_a,
        max_charge_current_a=ratings.max_charge_current_a,
        nominal_voltage_v=ratings.nominal_voltage_v,
        provenance=provenance,
    )


def _fit_summary(f: TemperatureFit) -> dict[str, Any]:
    ok = [p for p in f.pulses if p.ok]
    return {
        "ambient_c": f.ambient_c,
        "cell_temperature_c": f.temperature_c,
        "file": f.record.source.name,
        "capacity_ah": round(f.rests.capacity_ah, 5),
        "rest_offset_mean_mv": round(f.rests.offset_mean_v * 1e3, 2),
        "rest_fit_rmse_mv": round(f.rests.rmse_v * 1e3, 2),
        "rest_points": f.rests.n_points,
        "pulse_sets_fitted": len(ok),
        "pulse_sets_rejected": [
            {"soc": round(p.soc, 3), "reason": p.reason} for p in f.pulses if not p.ok
        ],
        "pulse_fit_rmse_mv": {
            "median": round(float(np.median([p.rmse_v for p in ok])) * 1e3, 2),
            "max": round(float(np.max([p.rmse_v for p in ok])) * 1e3, 2),
            "per_set": [[round(p.soc, 3), round(p.rmse_v * 1e3, 2)] for p in ok],
        },
    }


def fit_panasonic(
    registry: Registry,
    options: HppcFitOptions | None = None,
    ratings: CellRatings = PANASONIC_18650PF,
    command: str = "",
) -> tuple[CellParameters, list[TemperatureFit], OcvCurve]:
    """The HPPC + C/20 route: parameters with provenance (inputs + sha256, residuals)."""
    opts = options or HppcFitOptions()
    c20_entry, hppc_entries = panasonic_inputs(registry)
    if opts.temperatures_c is not None:
        wanted = set(opts.temperatures_c)
        hppc_entries = [f for f in hppc_entries if f.ambient_c in wanted]
        if not hppc_entries:
            raise DataError(f"no HPPC file at the requested temperatures {sorted(wanted)}")
    ocv25 = ocv_from_slow_cycle(_load_verified(registry, c20_entry))
    fits: list[TemperatureFit] = []
    columns: list[np.ndarray] = []
    for entry in track(hppc_entries, desc="fit battery: HPPC tests", unit=" temperature"):
        fit, column = fit_temperature(registry, entry, ocv25, ratings, opts)
        fits.append(fit)
        columns.append(column)
    inputs = [c20_entry, *hppc_entries]
    provenance: dict[str, Any] = {
        "source": ratings.source,
        "method": (
            f"{opts.n_rc}RC ECM. OCV: mean of the 25 °C C/20 discharge and charge branches, each "
            "normalised by its own Ah"
            + (
                ", plus per temperature the offset of the relaxed HPPC pre-set rest voltages "
                "(linear in SoC)"
                if opts.ocv_mode == "rests"
                else ""
            )
            + ". Capacity per temperature: least-squares fit of V_rest = OCV25(1 - Ah/Q) + c to "
            "the HPPC pre-set rests. R0, R_k, tau_k per SoC level and temperature: each complete "
            f"HPPC pulse up to {opts.max_pulse_c_rate:g} C fitted with its relaxation by "
            "least_squares(trf) with bounds (project ECM, first loaded/unloaded sample left out), "
            "pulses failing the checks dropped, the rest averaged per level"
            + (
                "; second pass with tau_k fixed at the per-temperature median over SoC levels"
                if opts.tau_per_temperature
                else ""
            )
            + "; levels without an accepted pulse interpolated in SoC. "
            "No drive-cycle data used."
        ),
        "formula": "V = OCV(soc,T) - R0(soc,T) i - sum_k v_k; "
        "v_k <- exp(-dt/tau_k) v_k + R_k (1 - exp(-dt/tau_k)) i; "
        "soc <- soc - i dt / (3600 Q(T))",
        "options": asdict(opts),
        "ocv_c20": {
            "discharge_ah": round(ocv25.discharge_ah, 5),
            "charge_ah": round(ocv25.charge_ah, 5),
            "current_a": round(ocv25.current_a, 5),
            "combination": "mean of the two branches at equal SoC",
        },
        "input_files": [
            {"dataset": f.dataset, "path": f.path, "sha256": f.sha256, "test": f.test}
            for f in inputs
        ],
        "fit_residuals": [_fit_summary(f) for f in fits],
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    if command:
        provenance["command"] = command
    if opts.fit_current_delay and any(f.edges for f in fits):
        note("fit battery: current-to-voltage skew on the pulse edges ...")
        delay = fit_current_delay({f.temperature_c: list(f.edges) for f in fits}, DELAY_MODEL_N_RC)
        provenance["measurement_chain"] = delay.to_provenance(PANASONIC)
    params = build_parameters(ocv25, fits, columns, ratings, opts, provenance)
    if not all(math.isfinite(float(v)) for v in params.r0_ohm.values.ravel()):
        raise DataError("fitted R0 table contains non-finite values")
    return params, fits, ocv25
