"""The measured-data diagnoses of docs/diagnose.md, end to end (never touches ``holdout/``)::

    .venv/bin/python -m sim_harness.diagnose.realdata panasonic --out OUT [--data-dir D]
    .venv/bin/python -m sim_harness.diagnose.realdata bmw --out OUT [--data-dir D]
    .venv/bin/python -m sim_harness.diagnose.realdata panasonic-multi --out OUT [--data-dir D]
    .venv/bin/python -m sim_harness.diagnose.realdata blind --out OUT [--data-dir D]

``panasonic``: writes the generic CSVs (1 s block means) and the OCV CSV (25 °C C/20, discharge
and charge branches each normalised by its own Ah, averaged), then runs
``powerctl diagnose battery``: (1) 25 °C alone, 1RC baseline fitted on US06, validated on LA92,
the result saved as a parameter file; (2) that 25 °C model (``--params``) on 0 °C and on −10 °C
(CAL US06, VAL LA92 at each temperature). ``bmw``: ``powerctl diagnose vehicle`` with the
baseline of Falai et al. (2022) fitted on the calibration trips of docs/vehicle.md, validated
on its validation trips.
``blind`` (also ``powerctl diagnose blind``; ``--fast``: ``BLIND_FAST``): the real-data blind
cases (``sim_harness.diagnose.blind``): at 25, 10 and 0 °C two record sets each (CAL two cycles
of different mean current, VAL a third), a current offset, a current gain, an OCV offset and a
capacity fade injected one at a time, each against a control run on the same records, from the
plain baseline and from the control's fitted model held fixed; the failing cases of a single
CAL cycle (25 °C, CAL US06, VAL LA92, start SoC 1.0, 1 s, +0.08 and +0.03 A, both OCV routes);
a current lag (a 1 s first-order filter on the voltage channel; 0.5 s records, CAL US06, VAL
LA92 at 25 and 0 °C); a detection sweep of smaller and larger sizes on the first record set of
each temperature; each injection also named relative to its control (``blind.relative_mark``); a
constant auxiliary load on two BMW i3 trip pairs. Prints the table, writes ``OUT/blind.json``,
``OUT/blind.md`` (the tables as Markdown) and ``OUT/blind_full_report.txt`` (one loop report
with intervals and an untouched score record).
``panasonic-multi``: one diagnosis for every temperature — the pulse-test (HPPC) model
(``config/cells/panasonic_18650pf_2rc.json``, SoC × temperature tables) as the given baseline,
CAL = Cycle_1 at 25, 10, 0, −10 and −20 °C, VAL = LA92 at the same temperatures, start SoC 1.0
(every drive cycle starts after a full charge), up to 5 steps, records block-averaged to
``MULTI_FIT_PERIOD_S`` (0.2 s, not 1 s: the current-dependent resistance is nonlinear in the
current, and a 1 s mean flattens the peaks that show it); the records' current is delayed by that
file's measurement chain (the tester's 37.7 ms current-to-voltage skew, as ``validate battery``
applies it), and the saved file carries the same chain; writes
``OUT/panasonic_18650pf_diagnosed.json`` (shipped as ``config/cells/``).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.cli_contract import atomic_output, write_text_atomic
from controller.errors import InputError
from sim_harness.datasets.registry import resolve_data_dir

if TYPE_CHECKING:
    from controller.battery.params import CellParameters
    from sim_harness.diagnose.battery import BatteryProblem, CellData
    from sim_harness.diagnose.blind import MakeProblem

CAPACITY_AH = 2.9
PANASONIC_C20 = "25degC/c20_ocv_and_capacity/05-08-17_13.26 C20 OCV Test_C20_25dC.mat"
PANASONIC_CYCLES = {
    "25C_US06": "25degC/drive_cycles/03-20-17_01.43 25degC_US06_Pan18650PF.mat",
    "25C_LA92": "25degC/drive_cycles/03-21-17_09.38 25degC_LA92_Pan18650PF.mat",
    "0C_US06": "0degC/drive_cycles/06-02-17_04.58 0degC_US06_Pan18650PF.mat",
    "0C_LA92": "0degC/drive_cycles/06-01-17_10.36 0degC_LA92_Pan18650PF.mat",
    "n10C_US06": "n10degC/drive_cycles/06-07-17_08.39 n10degC_US06_Pan18650PF.mat",
    "n10C_LA92": "n10degC/drive_cycles/06-07-17_08.39 n10degC_LA92_Pan18650PF.mat",
    "10C_LA92": "10degC/drive_cycles/03-27-17_09.06 10degC_LA92_Pan18650PF.mat",
    "n20C_LA92": "n20degC/drive_cycles/06-23-17_23.35 n20degC_LA92_Pan18650PF.mat",
}
# The split and the mass of docs/vehicle.md (the vehicle fit), so the figures compare.
# panasonic-multi: CAL and VAL records per temperature (never the same cycle in both)
PANASONIC_MULTI_CAL = {
    "25C_Cycle_1": "25degC/drive_cycles/03-18-17_02.17 25degC_Cycle_1_Pan18650PF.mat",
    "0C_Cycle_1": "0degC/drive_cycles/05-30-17_12.56 0degC_Cycle_1_Pan18650PF.mat",
    "n10C_Cycle_1": "n10degC/drive_cycles/06-10-17_11.25 n10degC_Cycle_1_Pan18650PF.mat",
    "10C_Cycle_1": "10degC/drive_cycles/03-28-17_12.51 10degC_Cycle_1_Pan18650PF.mat",
    "n20C_Cycle_1": "n20degC/drive_cycles/06-24-17_04.29 n20degC_Cycle_1_Pan18650PF.mat",
}
PANASONIC_MULTI_VAL = ("25C_LA92", "0C_LA92", "n10C_LA92", "10C_LA92", "n20C_LA92")
MULTI_FIT_PERIOD_S = 0.2
PANASONIC_2RC = Path(__file__).resolve().parents[2] / "config" / "cells" / \
    "panasonic_18650pf_2rc.json"
BMW_CAL = ["TripA01", "TripA03", "TripA05", "TripA07", "TripA09", "TripB02", "TripB05",
           "TripB11", "TripB16"]
BMW_VAL = ["TripA02", "TripA04", "TripA06", "TripA08", "TripA10", "TripB03", "TripB06",
           "TripB13", "TripB17"]
BMW_MASS_KG = 1270.0  # kerb mass 1195 kg (DIN) + 75 kg driver, as docs/vehicle.md
# blind: record sets per temperature (name → (CAL cycles, VAL cycle)), the injected sizes, the
# fit period and step budget of the matrix (drift effects are slow: 5 s blocks keep them)
BLIND_RECORDS = {
    "25C_US06": PANASONIC_CYCLES["25C_US06"],
    "25C_LA92": PANASONIC_CYCLES["25C_LA92"],
    "25C_HWFET": "25degC/drive_cycles/03-20-17_05.56 25degC_HWFTa_Pan18650PF.mat",
    "25C_Cycle_1": PANASONIC_MULTI_CAL["25C_Cycle_1"],
    "25C_Cycle_2": "25degC/drive_cycles/03-19-17_03.25 25degC_Cycle_2_Pan18650PF.mat",
    "10C_US06": "10degC/drive_cycles/03-27-17_09.06 10degC_US06_Pan18650PF.mat",
    "10C_LA92": PANASONIC_CYCLES["10C_LA92"],
    "10C_HWFET": "10degC/drive_cycles/03-27-17_09.06 10degC_HWFET_Pan18650PF.mat",
    "10C_Cycle_1": PANASONIC_MULTI_CAL["10C_Cycle_1"],
    "10C_Cycle_2": "10degC/drive_cycles/03-28-17_18.18 10degC_Cycle_2_Pan18650PF.mat",
    "0C_US06": PANASONIC_CYCLES["0C_US06"],
    "0C_LA92": PANASONIC_CYCLES["0C_LA92"],
    "0C_HWFET": "0degC/drive_cycles/06-02-17_10.43 0degC_HWFET_Pan18650PF.mat",
    "0C_Cycle_1": PANASONIC_MULTI_CAL["0C_Cycle_1"],
    "0C_Cycle_2": "0degC/drive_cycles/05-30-17_20.16 0degC_Cycle_2_Pan18650PF.mat",
}
BLIND_SETS = {f"{t}_{k}": ([f"{t}_{a}" for a in cal], f"{t}_{v}")
              for t in ("25C", "10C", "0C")
              for k, (cal, v) in {"A": (("US06", "HWFET"), "LA92"),
                                  "B": (("Cycle_1", "US06"), "Cycle_2")}.items()}
BLIND_SIZES = {"current_offset": 0.08, "current_gain": 1.05, "ocv_offset": 0.02,
               "capacity_fade": 0.95}
# the detection sweep: sizes of each injection on the first record set of each temperature
# (set A; at 25 °C more sizes, at 10 and 0 °C one smaller and one larger than the matrix's)
BLIND_SWEEP = {"current_offset": (0.005, 0.01, 0.02, 0.04), "current_gain": (1.01, 1.02, 1.1),
               "ocv_offset": (0.005, 0.01, 0.04), "capacity_fade": (0.98, 0.97, 0.9)}
BLIND_SWEEP_COLD = {"current_offset": (0.02, 0.16), "current_gain": (1.02, 1.1),
                    "ocv_offset": (0.01, 0.04), "capacity_fade": (0.97, 0.9)}
#: the sweep's upward ladder, ending at its ceiling (a large, plainly physical fault: a third
#: of an ampere of Hall offset on a 2.9 Ah cell, a 30 % gain error, 160 mV on the voltage
#: channel, a cell at 80 % of its capacity, a 2 s current lag — the lag candidate's own upper
#: bound: a longer lag is outside the loop's vocabulary, the fit stops there; every ceiling
#: lies inside its candidate's parameter range, a test checks it): after the fixed sizes (and the
#: matrix's own size), the next larger size is tried while the largest size tried is not named
#: in all four ways (from the baseline, on the control's model, each greedy and relative to the
#: control), so every sweep line ends in a smallest named size or "none up to" the ceiling
BLIND_SWEEP_UP = {"current_offset": (0.08, 0.16, 0.32), "current_gain": (1.1, 1.2, 1.3),
                  "ocv_offset": (0.04, 0.08, 0.16), "capacity_fade": (0.9, 0.8),
                  "current_lag": (1.0, 2.0)}
BLIND_FIT_PERIOD_S = 5.0
#: the step budget of the matrix: room for the records' own effects (a capacity against the
#: nominal one, a lag, a charge-direction ramp, a second branch take steps before an injection
#: does) and for the injection after them
BLIND_MAX_STEPS = 4
BLIND_SINGLE_CYCLE_OFFSETS_A = (0.08, 0.03)
# the current lag (a fast effect: 0.5 s records — in 1 s blocks a lag of one block is mostly
# inside the block and looks like a smaller R0 —, one CAL cycle): per temperature (CAL, VAL), the
# lag injected [s], and the smaller lags of the detection sweep (25 °C)
BLIND_LAG_SETS = {"25C": ("25C_US06", "25C_LA92"), "10C": ("10C_US06", "10C_LA92"),
                  "0C": ("0C_US06", "0C_LA92")}
BLIND_LAG_S = 1.0
#: the temperatures whose 1 s lag is a main case of the matrix (the others: sweep rows only)
BLIND_LAG_MAIN = ("25C", "0C")
BLIND_LAG_SWEEP_S = {"25C": (0.3, 0.5), "10C": (0.5,), "0C": ()}
BLIND_LAG_PERIOD_S = 0.5
BLIND_TRIPS = (("TripA01", "TripA02"), ("TripB02", "TripB03"))
#: the fast subset (``--fast``; the test suite): one record set, two injections, one trip pair
BLIND_FAST: dict[str, tuple[str, ...]] = {"sets": ("25C_A",),
                                          "effects": ("current_offset", "capacity_fade")}
BLIND_AUX_W = 500.0


def panasonic_inputs(data_dir: Path, out: Path, cycles: dict[str, str] | None = None,
                     current_delay_s: float = 0.0,
                     period_s: float | None = None) -> dict[str, Path]:
    """Generic CSVs of the cycles used (default ``PANASONIC_CYCLES``) as block means over
    ``period_s`` (default the loop's ``FIT_PERIOD_S``, 1 s) and ocv.csv; returns name → path.
    ``current_delay_s`` [s]: the tester's current-to-voltage skew (the pulse-test file's
    measurement chain), applied to each record's current before the block means, as
    ``powerctl validate battery`` applies it to the same records."""
    from sim_harness.datasets.loaders import load_panasonic_mat
    from sim_harness.diagnose.battery_data import FIT_PERIOD_S
    from sim_harness.diagnose.refit import block_csvs
    from sim_harness.identify.ocv import ocv_from_slow_cycle

    root = data_dir / "panasonic-18650pf"
    paths: dict[str, Path] = {}
    ocv = ocv_from_slow_cycle(load_panasonic_mat(root / PANASONIC_C20), n_points=101)
    p = out / "ocv.csv"
    with atomic_output(p) as fh:
        w = csv.writer(fh)
        w.writerow(["soc", "ocv_v"])
        for s, v in zip(ocv.soc, ocv.ocv_v, strict=True):
            w.writerow([f"{s:.4f}", f"{v:.5f}"])
    paths["ocv"] = p
    made = block_csvs({f"panasonic_{name}": root / rel
                       for name, rel in (cycles or PANASONIC_CYCLES).items()},
                      out, current_delay_s, FIT_PERIOD_S if period_s is None else period_s)
    return {**paths, **{name: made[f"panasonic_{name}"] for name in cycles or PANASONIC_CYCLES}}


def _powerctl(argv: list[str]) -> int:
    from controller.cli import main

    print("$ powerctl " + " ".join(f'"{a}"' if " " in a else a for a in argv), flush=True)
    return main(argv)


def _summary(path: Path) -> dict[str, object]:
    rep = json.loads(path.read_text())
    return {"baseline_rmse": rep["baseline"]["rmse"], "unit": rep["baseline"]["unit"],
            "steps": [(s["effect"], s["rmse_after"]) for s in rep["steps"]],
            "final_rmse": rep["final"]["rmse"], "unexplained": rep["unexplained"]}


def run_panasonic(data_dir: Path, out: Path, params25: str | None = None) -> dict[str, object]:
    """The three battery experiments (module docstring). With ``params25`` (a parameter file
    identified at 25 °C only, e.g. ``powerctl fit battery --temperatures 25``) the 25 °C
    diagnosis starts from it instead of the 1RC fitted on US06."""
    f = panasonic_inputs(data_dir, out)
    common = ["--ocv", str(f["ocv"]), "--capacity-ah", str(CAPACITY_AH), "--quiet"]
    results: dict[str, object] = {}
    p25 = out / "panasonic_25C_diagnosed.json"
    j = out / "diag_25C.json"
    base = ["--params", params25] if params25 else []
    _powerctl(["diagnose", "battery", "--data", str(f["25C_US06"]), "--validate",
               str(f["25C_LA92"]), *common, *base, "--json", str(j), "--save-params", str(p25),
               "--plots", str(out / "plots_25C")])
    results["25C"] = _summary(j)
    for tag in ("0C", "n10C"):
        j = out / f"diag_{tag}_with_25C_model.json"
        _powerctl(["diagnose", "battery", "--data", str(f[f"{tag}_US06"]), "--validate",
                   str(f[f"{tag}_LA92"]), *common, "--params", str(p25), "--json", str(j),
                   "--save-params", str(out / f"panasonic_{tag}_diagnosed.json"),
                   "--plots", str(out / f"plots_{tag}")])
        results[tag] = _summary(j)
    return results


def run_panasonic_multi(data_dir: Path, out: Path) -> dict[str, object]:
    """One diagnosis over five temperatures from the pulse-test model (module docstring); the
    records get the pulse-test file's measurement chain (its current delay), and so does the saved
    file (``_name_shipped_file``), so the loop fits what ``validate battery`` later scores."""
    from controller.battery.params import load_cell_parameters
    from sim_harness.datasets.measurement import PROVENANCE_KEY, chain_of
    from sim_harness.datasets.registry import PANASONIC

    base_prov = load_cell_parameters(PANASONIC_2RC).provenance
    chain = chain_of(base_prov)
    if chain is not None and chain.dataset != PANASONIC:  # validate's applies_to test
        chain = None
    f = panasonic_inputs(data_dir, out, {**PANASONIC_CYCLES, **PANASONIC_MULTI_CAL},
                         0.0 if chain is None else chain.current_delay_s, MULTI_FIT_PERIOD_S)
    j = out / "diag_multi.json"
    _powerctl(["diagnose", "battery", "--data", *[str(f[k]) for k in PANASONIC_MULTI_CAL],
               "--validate", *[str(f[k]) for k in PANASONIC_MULTI_VAL], "--ocv", str(f["ocv"]),
               "--capacity-ah", str(CAPACITY_AH), "--params", str(PANASONIC_2RC),
               "--initial-soc", "1.0", "--max-steps", "5", "--fit-period-s",
               str(MULTI_FIT_PERIOD_S), "--quiet", "--json", str(j),
               "--save-params", str(out / "panasonic_18650pf_diagnosed.json"),
               "--plots", str(out / "plots_multi")])
    _name_shipped_file(data_dir, out / "panasonic_18650pf_diagnosed.json",
                       None if chain is None else base_prov[PROVENANCE_KEY])
    return {"multi": _summary(j)}


def _name_shipped_file(data_dir: Path, path: Path,
                       chain_block: dict[str, object] | None) -> None:
    """Name the saved file, add the measured records it came from (path and sha256) and
    ``chain_block``, the measurement chain applied to the loop's records (None: none was)."""
    from dataclasses import replace

    from controller.battery.params import load_cell_parameters, save_cell_parameters
    from sim_harness.datasets.measurement import PROVENANCE_KEY
    from sim_harness.datasets.registry import sha256_of

    root = data_dir / "panasonic-18650pf"
    params = load_cell_parameters(path)
    prov = dict(params.provenance)
    if chain_block is not None:
        prov[PROVENANCE_KEY] = {**chain_block, "inherited_from": PANASONIC_2RC.name}
    prov["command"] = ("python -m sim_harness.diagnose.realdata panasonic-multi --out OUT "
                       "(docs/diagnose.md)")
    prov["calibration_records"] = {rel: sha256_of(root / rel)
                                   for rel in PANASONIC_MULTI_CAL.values()}
    prov["validation_records"] = {PANASONIC_CYCLES[k]: sha256_of(root / PANASONIC_CYCLES[k])
                                  for k in PANASONIC_MULTI_VAL}
    prov["ocv_record"] = {PANASONIC_C20: sha256_of(root / PANASONIC_C20)}
    prov["base_params_sha256"] = sha256_of(PANASONIC_2RC)
    save_cell_parameters(replace(params, name="panasonic_18650pf_diagnosed", provenance=prov),
                         path)


def run_bmw(data_dir: Path, out: Path) -> dict[str, object]:
    """Falai et al. (2022)'s baseline on the calibration trips, scored on the validation trips."""
    root = data_dir / "bmw-i3-real-driving"
    j = out / "diag_bmw.json"
    _powerctl(["diagnose", "vehicle", "--data", *[str(root / f"{t}.csv") for t in BMW_CAL],
               "--validate", *[str(root / f"{t}.csv") for t in BMW_VAL],
               "--mass-kg", str(BMW_MASS_KG), "--json", str(j), "--quiet",
               "--save-params", str(out / "bmw_i3_diagnosed.json"),
               "--plots", str(out / "plots_bmw")])
    rep = json.loads(j.read_text())
    res: dict[str, object] = _summary(j)
    res["baseline_trips"] = rep["baseline_model"]["validation_trips"]
    res["final_trips"] = rep["final"]["model"]["validation_trips"]
    return res


def _discharge_branch_ocv(data_dir: Path, out: Path) -> Path:
    """The OCV from the C/20 discharge branch alone, +6 mV for its IR drop (the other route a
    user takes), as an OCV CSV."""
    from sim_harness.datasets.loaders import load_panasonic_mat
    from sim_harness.identify.ocv import ocv_from_slow_cycle

    ocv = ocv_from_slow_cycle(load_panasonic_mat(data_dir / "panasonic-18650pf" / PANASONIC_C20),
                              n_points=101)
    v = np.maximum.accumulate(ocv.discharge_v + 0.006 + 1e-9 * np.arange(ocv.soc.size))
    p = out / "ocv_discharge_branch.csv"
    with atomic_output(p) as fh:
        w = csv.writer(fh)
        w.writerow(["soc", "ocv_v"])
        for soc, x in zip(ocv.soc, v, strict=True):
            w.writerow([f"{soc:.4f}", f"{x:.5f}"])
    return p


def run_blind(data_dir: Path, out: Path, fast: bool = False,
              say: Callable[[str], None] = print, quiet: bool = False,
              plots: Path | None = None) -> dict[str, object]:
    """The blind matrix (module docstring); prints each case as it is done and the tables
    (``say``; ``quiet``: the tables only) and writes ``OUT/blind.json`` and ``OUT/blind.md``.
    ``fast``: the subset of ``BLIND_FAST`` (one record set, two injections, one trip pair);
    ``plots``: a folder for the residual plots of every battery case (``blind.battery_case``)."""
    from dataclasses import asdict, replace

    from sim_harness.diagnose.battery import BatteryProblem
    from sim_harness.diagnose.battery_data import load_cell_data
    from sim_harness.diagnose.blind import (
        BATTERY_EFFECTS,
        RELATIVE_MARKS,
        BlindRow,
        battery_case,
        format_counts,
        format_detection,
        format_relative_counts,
        format_rows,
        markdown_rows,
        next_sweep_size,
        relative_mark,
        vehicle_case,
    )
    from sim_harness.diagnose.core import MIN_GAIN_BATTERY, format_table, run_loop
    from sim_harness.diagnose.vehicle import load_vehicle_records
    from sim_harness.identify.drive import load_ocv_csv

    def say_case(text: str) -> None:
        if not quiet:
            say(text)

    rows: list[BlindRow] = []
    sets = {k: BLIND_SETS[k] for k in BLIND_FAST["sets"]} if fast else BLIND_SETS
    sizes = ({k: BLIND_SIZES[k] for k in BLIND_FAST["effects"]} if fast else BLIND_SIZES)
    needed = {k for cal, val in sets.values() for k in (*cal, val)}
    if not fast:
        needed |= {f"{v[:3]}_Cycle_2" for _, v in list(BLIND_SETS.values())[:1]}
        f1 = panasonic_inputs(data_dir, out, {k: BLIND_RECORDS[k] for k in ("25C_US06",
                                                                            "25C_LA92")})
    (out / "blocks").mkdir(exist_ok=True)
    f5 = panasonic_inputs(data_dir, out / "blocks", {k: BLIND_RECORDS[k] for k in needed},
                          period_s=BLIND_FIT_PERIOD_S)

    def problem_of(ocv_path: Path) -> MakeProblem:
        ocv = load_ocv_csv(ocv_path)

        def make(cal: Sequence[CellData], val: Sequence[CellData],
                 model: CellParameters | None) -> BatteryProblem:
            return BatteryProblem(cal, val, ocv.soc, ocv.ocv_v, CAPACITY_AH, model,
                                  initial_soc=1.0)
        return make

    def load(path: Path, period: float) -> CellData:
        return load_cell_data(path, CAPACITY_AH, 2.5, period)

    def case(label: str, effect: str, size: float, make: MakeProblem, cal: list[CellData],
             val: list[CellData], control: Any) -> tuple[BlindRow, Any]:
        row, control = battery_case(label, effect, size, make, cal, val,
                                    make(cal, val, None).ocv_table, CAPACITY_AH, control,
                                    plots=plots, max_steps=BLIND_MAX_STEPS)
        say_case(format_rows([row], "mV"))
        return row, control

    if not fast:
        # the single-cycle cases (one CAL cycle, the offset on a new user's first try): 1 s, both
        # OCV routes
        routes = {"averaged branches": f1["ocv"],
                  "discharge branch": _discharge_branch_ocv(data_dir, out)}
        for route, ocv_path in routes.items():
            make = problem_of(ocv_path)
            cal, val = [load(f1["25C_US06"], 1.0)], [load(f1["25C_LA92"], 1.0)]
            control = None
            for size in BLIND_SINGLE_CYCLE_OFFSETS_A:
                row, control = case(f"25C CAL US06 ({route})", "current_offset", size, make,
                                    cal, val, control)
                rows.append(row)
    make = problem_of(f5["ocv"])
    sweep: list[BlindRow] = []
    if not fast:
        (out / "lag").mkdir(exist_ok=True)
        fl = panasonic_inputs(data_dir, out / "lag",
                              {k: BLIND_RECORDS[k] for pair in BLIND_LAG_SETS.values()
                               for k in pair}, period_s=BLIND_LAG_PERIOD_S)
        for temp, (cal_name, val_name) in BLIND_LAG_SETS.items():
            cal = [load(fl[cal_name], BLIND_LAG_PERIOD_S)]
            val = [load(fl[val_name], BLIND_LAG_PERIOD_S)]
            label = f"{temp} CAL US06 ({BLIND_LAG_PERIOD_S:g} s)"
            control = None
            tried: list[BlindRow] = []
            for size in (BLIND_LAG_S, *BLIND_LAG_SWEEP_S[temp]):
                row, control = case(label, "current_lag", size, make, cal, val, control)
                tried.append(row)
                (rows if size == BLIND_LAG_S and temp in BLIND_LAG_MAIN else sweep).append(row)
            while (up := next_sweep_size("current_lag", BLIND_SWEEP_UP["current_lag"],
                                          tried)) is not None:
                row, control = case(label, "current_lag", up, make, cal, val, control)
                tried.append(row)
                sweep.append(row)
    for name, (cal_names, val_name) in sets.items():
        cal = [load(f5[k], BLIND_FIT_PERIOD_S) for k in cal_names]
        val = [load(f5[val_name], BLIND_FIT_PERIOD_S)]
        label = f"{name[:-2]} CAL {'+'.join(n.split('_', 1)[1] for n in cal_names)}"
        control = None
        main_of: dict[str, BlindRow] = {}
        for effect, size in sizes.items():
            row, control = case(label, effect, size, make, cal, val, control)
            rows.append(row)
            main_of[effect] = row
        if fast or not name.endswith("_A"):
            continue
        # the detection sweep, the first record set of each temperature, then up its ladder
        for effect, fixed in (BLIND_SWEEP if name.startswith("25C") else
                              BLIND_SWEEP_COLD).items():
            tried = [main_of[effect]]
            for size in fixed:
                row, control = case(label, effect, size, make, cal, val, control)
                tried.append(row)
                sweep.append(row)
            while (up := next_sweep_size(effect, BLIND_SWEEP_UP[effect], tried)) is not None:
                row, control = case(label, effect, up, make, cal, val, control)
                tried.append(row)
                sweep.append(row)
    if not fast:
        # one full report with sizes, intervals and an untouched score record: the first
        # record set with the +0.08 A offset, Cycle_2 (in neither CAL nor VAL) as the score
        first_cal, first_val = next(iter(BLIND_SETS.values()))
        clean = [load(f5[k], BLIND_FIT_PERIOD_S)
                 for k in (*first_cal, first_val, f"{first_val[:3]}_Cycle_2")]
        shifted = [replace(r, current_a=r.current_a + BLIND_SIZES["current_offset"])
                   for r in clean]
        shown = make(shifted[:-2], shifted[-2:-1], None)
        shown.scores = tuple(shifted[-1:])
        full = (f"full report, {first_val[:3]} CAL {' + '.join(first_cal)}, VAL {first_val}, "
                f"score Cycle_2, +{BLIND_SIZES['current_offset']:g} A on every record:\n"
                + format_table(shown, run_loop(shown, max_steps=BLIND_MAX_STEPS,
                                               min_gain=MIN_GAIN_BATTERY)))
        say(full)
        write_text_atomic(out / "blind_full_report.txt", full + "\n")
    root = data_dir / "bmw-i3-real-driving"
    vrows = []
    for cal_trip, val_trip in BLIND_TRIPS[:1] if fast else BLIND_TRIPS:
        vrows.append(vehicle_case(f"BMW i3 CAL {cal_trip} VAL {val_trip}", BLIND_AUX_W,
                                  load_vehicle_records([str(root / f"{cal_trip}.csv")]),
                                  load_vehicle_records([str(root / f"{val_trip}.csv")]),
                                  BMW_MASS_KG))
        say_case(format_rows(vrows[-1:], "m/s"))
    main_rows = [r for r in rows if r.case in {s.case for s in sweep}]
    say("")
    say(format_rows(rows, "mV"))
    say(format_rows(vrows, "m/s"))
    say(format_counts(rows + sweep))
    say(format_relative_counts(rows + sweep))
    tables = [markdown_rows(rows), markdown_rows(vrows), format_counts(rows + sweep),
              format_relative_counts(rows + sweep)]
    if sweep:
        say("detection sweep (default --min-gain):")
        say(format_rows(sweep, "mV"))
        say(format_detection(sweep + main_rows))
        ceilings = ", ".join(f"{e} {ladder[-1]:g}" for e, ladder in BLIND_SWEEP_UP.items())
        tables += [markdown_rows(sweep),
                   "Detection sweep (default --min-gain), the first record set of each "
                   "temperature: the fixed sizes, then the next larger size of the ladder while "
                   "the largest tried is not named in all four ways, up to the ceiling ("
                   f"{ceilings}; current lag at {BLIND_LAG_PERIOD_S:g} s, CAL US06, VAL LA92); "
                   "per size: y exact, t twin where inseparable, b named in both runs and sized "
                   "against the control, n (from the baseline / on the "
                   "control's model; then the same relative to the control).",
                   format_detection(sweep + main_rows)]
    res: dict[str, object] = {"battery": [asdict(r) for r in rows],
                              "vehicle": [asdict(r) for r in vrows],
                              "sweep": [asdict(r) for r in sweep]}
    write_text_atomic(out / "blind.json", json.dumps(res, indent=1, ensure_ascii=False))
    write_text_atomic(out / "blind.md", "\n\n".join(tables) + "\n")
    clean_sets = {r.case: r.added_on_clean for r in rows + sweep}
    relative = {f"relative_{where}": {m: sum(relative_mark(r, top) == m for r in rows)
                                      for m in RELATIVE_MARKS}
                for where, top in (("from_baseline", False), ("on_control_model", True))}
    return {**relative, "named": sum(r.ok_name for r in rows + vrows),
            "twin_accepted": sum(r.twin_ok for r in rows),
            "named_in_both_sized": sum(r.both_ok for r in rows + vrows),
            "named_on_control_model": sum(r.ok_name_on_control for r in rows),
            "twin_accepted_on_control_model": sum(r.twin_ok_on_control for r in rows),
            "clean_sets_with_an_effect_added_on_control_model":
                sum(bool(v) for v in clean_sets.values()),
            "clean_sets_with_an_injection_effect_added_on_control_model":
                sum(bool({n for n, _, _ in BATTERY_EFFECTS.values()} & set(v))
                    for v in clean_sets.values()),
            "clean_sets": len(clean_sets),
            "sized": sum(r.ok_size for r in rows + vrows),
            "sized_on_control_model": sum(r.ok_size_on_control for r in rows),
            "cases": len(rows) + len(vrows), "battery_cases": len(rows)}


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m sim_harness.diagnose.realdata")
    ap.add_argument("dataset", choices=("panasonic", "panasonic-multi", "bmw", "blind"))
    ap.add_argument("--out", required=True)
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--params25", default=None,
                    help="panasonic: a 25 °C-only parameter file as the starting model")
    ap.add_argument("--fast", action="store_true",
                    help="blind: the fast subset (one record set, two injections, one trip pair)")
    args = ap.parse_args(argv)
    try:
        data_dir = resolve_data_dir(args.data_dir)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        if args.dataset == "panasonic":
            res = run_panasonic(data_dir, out, args.params25)
        elif args.dataset == "panasonic-multi":
            res = run_panasonic_multi(data_dir, out)
        elif args.dataset == "blind":
            res = run_blind(data_dir, out, fast=args.fast)
        else:
            res = run_bmw(data_dir, out)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_text_atomic(out / f"summary_{args.dataset}.json",
                      json.dumps(res, indent=1, ensure_ascii=False))
    print(json.dumps(res, indent=1, ensure_ascii=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
