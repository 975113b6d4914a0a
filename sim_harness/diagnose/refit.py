"""The route on a declared split (``sim_harness.datasets.split``), one step after another:

1. FIT and CHOOSE records → block-mean CSVs (the base file's measurement chain applied first);
2. ``powerctl diagnose battery``: the base file refitted on FIT, the effects chosen on CHOOSE;
3. the loop's file named: provenance with the split file and every record (relative data-set
   name and sha256), the measurement chain inherited from the base file;
4. ``powerctl validate limits --calibrate-out``: the voltage margin calibrated on FIT only;
5. ``powerctl validate battery`` and ``powerctl validate limits`` on SCORE only, for the file
   before (the shipped one) and after.

Every step is the command a user would run (its JSON in the output folder, its line printed).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.battery.params import CellParameters, load_cell_parameters, save_cell_parameters
from controller.cli_contract import atomic_output, write_text_atomic
from controller.errors import DataError
from sim_harness.datasets.registry import DatasetFile, Registry, sha256_of
from sim_harness.datasets.split import ResolvedSplit

#: The loop's start SoC of every drive cycle (each starts after a full charge).
INITIAL_SOC = 1.0
#: EKF recovery budget of the comparison [s]: a restart 20 points off must be below 2 points
#: and stay there within this long.
RECOVERY_BUDGET_S = 300.0


@dataclass(frozen=True)
class RouteOptions:
    """How the route runs (the command's options)."""

    fit_period_s: float = 0.2  # block means for the loop's fit [s]
    max_steps: int = 5  # most effects the loop adds
    min_gain: float = 0.10  # fraction of the CHOOSE RMSE an effect must cut
    choose_by: str = "pooled"  # how that cut is measured (``core.CHOOSE_BY``)
    tick_stride: int = 10  # validate limits: a window every N-th estimator tick
    jobs: int = 2
    config: str | None = None  # vehicle config of validate limits (None: its default)


def write_cell_csv(path: Path, t: np.ndarray, i: np.ndarray, v: np.ndarray,
                   temp: np.ndarray) -> None:
    """A generic cell CSV (time_s, current_a discharge positive, voltage_v, temperature_c)."""
    with atomic_output(path) as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "current_a", "voltage_v", "temperature_c"])
        for row in zip(t, i, v, temp, strict=True):
            w.writerow([f"{row[0]:.3f}", f"{row[1]:.5f}", f"{row[2]:.5f}", f"{row[3]:.3f}"])


def block_csvs(records: dict[str, Path], out: Path, current_delay_s: float,
               period_s: float) -> dict[str, Path]:
    """Generic CSVs ``out/<name>.csv`` of the records (name → .mat or CSV path) as block means
    over ``period_s`` [s], the current delayed by ``current_delay_s`` [s] (the tester's skew)
    first, as ``validate battery`` applies it to the same records."""
    from sim_harness.datasets.loaders import load_record
    from sim_harness.datasets.measurement import delayed_current
    from sim_harness.diagnose.battery_data import decimate

    paths: dict[str, Path] = {}
    for name, src in records.items():
        rec = load_record(src)
        current_a = delayed_current(rec.time_s, rec.current_a, current_delay_s)
        t, (i, v, temp) = decimate(rec.time_s, [current_a, rec.voltage_v, rec.temperature_c],
                                   period_s)
        p = out / f"{name}.csv"
        write_cell_csv(p, t - t[0], i, v, temp)
        paths[name] = p
    return paths


def write_ocv_csv(params: CellParameters, path: Path, temp_c: float = 25.0) -> None:
    """The file's OCV at ``temp_c`` [°C] as ``soc, ocv_v`` (the loop's OCV input; with a base
    file the loop runs on the file's own OCV table)."""
    grid = params.ocv_v.soc_grid
    ocv = params.ocv_v.evaluate(grid, np.full(grid.size, temp_c))
    with atomic_output(path) as fh:
        w = csv.writer(fh)
        w.writerow(["soc", "ocv_v"])
        for s, v in zip(grid, ocv, strict=True):
            w.writerow([f"{s:.6f}", f"{v:.6f}"])


def record_names(entries: list[DatasetFile] | tuple[DatasetFile, ...]) -> dict[str, str]:
    """Relative data-set name → sha256 (from the manifest, checked when resolved)."""
    return {f"{e.dataset}/{e.path}": e.sha256 for e in entries}


def name_cell_file(path: Path, name: str, provenance: dict[str, Any]) -> CellParameters:
    """Rename the loop's saved file and replace the machine paths of its provenance (the block
    CSVs it was fitted on) by ``provenance``: the records' data-set names and sha256."""
    params = load_cell_parameters(path)
    prov = {k: v for k, v in params.provenance.items()
            if k not in ("calibration_file", "calibration_sha256", "validation_file",
                         "validation_sha256", "ocv_file", "ocv_sha256", "base_params")}
    named = replace(params, name=name, provenance={**prov, **provenance})
    save_cell_parameters(named, path)
    return named


def _powerctl(argv: list[str]) -> None:
    from controller.cli import main

    print("$ powerctl " + " ".join(f'"{a}"' if " " in a else a for a in argv), flush=True)
    code = main(argv)
    if code != 0:
        raise DataError(f"powerctl {' '.join(argv[:2])} failed (exit {code}); see above")


def run_route(resolved: ResolvedSplit, registry: Registry, out: Path, before: Path,
              name: str, options: RouteOptions) -> dict[str, Any]:
    """Run the route (module docstring) into ``out``; returns the comparison (``compare``)."""
    from sim_harness.datasets.measurement import PROVENANCE_KEY, chain_of

    split = resolved.split
    base_path = split.base_params_path()
    base = load_cell_parameters(base_path)
    chain = chain_of(base.provenance)
    if chain is not None and chain.dataset != split.dataset:
        chain = None
    paths = {role: [registry.path_of(e) for e in resolved.records[role]]
             for role in resolved.records}
    blocks = out / "blocks"
    blocks.mkdir(parents=True, exist_ok=True)

    def csvs(role: str) -> list[str]:
        recs = {f"{role}_{j:02d}_{p.stem}".replace(" ", "_"): p
                for j, p in enumerate(paths[role])}
        made = block_csvs(recs, blocks, 0.0 if chain is None else chain.current_delay_s,
                          options.fit_period_s)
        return [str(made[k]) for k in recs]

    ocv = blocks / "ocv.csv"
    write_ocv_csv(base, ocv)
    loop_dir = out / "loop"
    loop_dir.mkdir(exist_ok=True)
    loop_file = loop_dir / f"{name}.json"
    capacity = float(np.max(base.capacity_ah.values))
    _powerctl(["diagnose", "battery", "--data", *csvs("fit"), "--validate", *csvs("choose"),
               "--ocv", str(ocv), "--capacity-ah", f"{capacity:g}", "--params", str(base_path),
               "--initial-soc", f"{INITIAL_SOC:g}", "--max-steps", str(options.max_steps),
               "--min-gain", f"{options.min_gain:g}", "--choose-by", options.choose_by,
               "--fit-period-s", f"{options.fit_period_s:g}", "--quiet",
               "--json", str(out / "diagnose.json"), "--save-params", str(loop_file),
               "--plots", str(out / "plots_diagnose")])
    prov: dict[str, Any] = {
        "source": "powerctl diagnose refit",
        "command": f"powerctl diagnose refit --split {split.source.name} --out OUT "
                   "(docs/limits.md)",
        "split": {"file": split.source.name, "sha256": sha256_of(split.source)},
        "base_params": base_path.name,
        "base_params_sha256": sha256_of(base_path),
        "calibration_records": record_names(resolved.records["fit"]),
        "validation_records": record_names(resolved.records["choose"]),
        "score_records": record_names(resolved.records["score"]),
        "records_note": "the loop fitted the calibration records and chose its effects on the "
                        "validation records as block means over fit_period_s; names and sha256 "
                        "are of the source records; the score records were used by no fit",
        "fit_period_s": options.fit_period_s,
        "max_steps": options.max_steps,
        "min_gain": options.min_gain,
        "choose_by": options.choose_by,
        "initial_soc": INITIAL_SOC,
    }
    if chain is not None:
        prov[PROVENANCE_KEY] = {**base.provenance[PROVENANCE_KEY],
                                "inherited_from": base_path.name}
    name_cell_file(loop_file, name, prov)
    final = out / f"{name}.json"
    common = ["--tick-stride", str(options.tick_stride), "--jobs", str(options.jobs),
              "--data-dir", str(registry.root), "--quiet"]
    if options.config is not None:
        common += ["--config", options.config]
    fit_mats = [str(p) for p in paths["fit"]]
    score_mats = [str(p) for p in paths["score"]]
    _powerctl(["validate", "limits", "--params", str(loop_file), "--data", *fit_mats,
               "--json", str(out / "fit_limits.json"), "--calibrate-out", str(final), *common])
    for label, params in (("before", before), ("after", final)):
        _powerctl(["validate", "battery", "--params", str(params), "--data", *score_mats,
                   "--json", str(out / f"score_battery_{label}.json"), "--jobs",
                   str(options.jobs), "--data-dir", str(registry.root), "--quiet"])
        _powerctl(["validate", "limits", "--params", str(params), "--data", *score_mats,
                   "--json", str(out / f"score_limits_{label}.json"),
                   "--plots", str(out / f"plots_score_{label}"), *common])
    return compare(out, before, final, resolved)


def _temperature_figures(battery: dict[str, Any], limits: dict[str, Any]) -> dict[float, Any]:
    """Per ambient: the open-loop, EKF and limit figures of one file on the score records."""
    out: dict[float, Any] = {}
    for s in battery["summary"]:
        temp = float(s["temperature_c"])
        files = [f for f in battery["files"] if f["temperature_c"] == s["temperature_c"]]
        recovered = [f for f in files if f["convergence_s"] is not None
                     and f["convergence_s"] <= RECOVERY_BUDGET_S]
        out[temp] = {
            "n_files": s["n_files"],
            "open_loop_rmse_mv": s["voltage_rmse_mv"],
            "soc_rmse_pct": s["soc_rmse_pct"],
            "convergence_s": s["convergence_s"],
            "n_not_converged": s["n_not_converged"],
            "n_recovered_within_budget": len(recovered),
            "recovery_budget_s": RECOVERY_BUDGET_S,
        }
    for s in limits["summary"]:
        temp = float(s["temperature_c"])
        out.setdefault(temp, {})["limits"] = {
            h: {k: fig[k] for k in ("low_soc_p99_abs_mv", "p99_abs_mv", "rmse_mv",
                                    "optimistic_window_pct", "coverage_pct",
                                    "nominal_coverage_pct", "n_windows",
                                    "discharge_limit_a")}
            for h, fig in s["horizons"].items()
        }
    return out


def compare(out: Path, before: Path, after: Path, resolved: ResolvedSplit) -> dict[str, Any]:
    """``out/refit.json``: the split, the cell files and, per ambient, the score records'
    figures before and after (from the JSON the scoring commands wrote)."""
    def load(name: str) -> Any:
        return json.loads((out / name).read_text(encoding="utf-8"))

    figures = {label: _temperature_figures(load(f"score_battery_{label}.json"),
                                           load(f"score_limits_{label}.json"))
               for label in ("before", "after")}
    temps = sorted(set(figures["before"]) | set(figures["after"]), reverse=True)
    result: dict[str, Any] = {
        "split": {"file": resolved.split.source.name,
                  "sha256": sha256_of(resolved.split.source),
                  **{role: resolved.names(role) for role in resolved.records}},
        "before": {"params": before.name, "sha256": sha256_of(before)},
        "after": {"params": after.name, "sha256": sha256_of(after)},
        "score": [{"temperature_c": t, "before": figures["before"].get(t),
                   "after": figures["after"].get(t)} for t in temps],
    }
    write_text_atomic(out / "refit.json", json.dumps(result, indent=1) + "\n")
    return result
