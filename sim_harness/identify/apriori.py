"""A-priori (not fitted) cell parameters from datasheet-level facts and stated assumptions.

For cells without pulse data. The assumptions dict is stored verbatim in the parameter file's
``provenance["assumptions"]`` so the tables can be rebuilt and checked (see the tests); after an
edit of the assumptions, ``python -m sim_harness.identify.apriori FILE...`` rewrites each file's
tables from them and dates the file's provenance with the rebuild's UTC day:

* OCV(SoC): full-cell OCV U_p(y) − U_n(x) from the electrode open-circuit-potential fits of
  Chen et al. (2020), J. Electrochem. Soc. 167, 080534 (LG M50, NMC811 | graphite-SiOx, 21700,
  5 Ah) with x = x0 + SoC (x100 − x0), y = y0 − SoC (y0 − y100); temperature-independent.
* R(SoC, T) = R_ref · (1 + a · e^(−SoC/s)) · exp(θ (1/T − 1/T_ref)) with T in kelvin, separate
  θ for R0 and for the RC resistances; τ constant.
* Capacity: one value (no temperature dependence).
* Voltage-margin model error (optional ``voltage_margin``): σ_model = a + b·|i| with
  a = base(H) × f(SoC) × g(T) and (optional ``resistance_error``) the resistance error
  b(H) = reference b(H) × r0_ref_ohm / reference R0 (a measured cell's calibrated b scaled by the
  R0 ratio: the same relative resistance error), stated, not measured (``kind`` "a_priori");
  each basis is written next to its numbers.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.battery.params import CellParameters, load_cell_parameters, save_cell_parameters
from controller.battery.tables import Table1D, Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.cli_contract import EXIT_BAD_INPUT, EXIT_OK, InputFile, OneLineParser, one_line
from controller.errors import DataError, InputError

_KELVIN = 273.15


def graphite_ocp_chen2020_v(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Graphite-SiOx electrode OCP [V vs Li] at stoichiometry x (Chen et al. 2020)."""
    out: NDArray[np.float64] = (
        1.9793 * np.exp(-39.3631 * x)
        + 0.2482
        - 0.0909 * np.tanh(29.8538 * (x - 0.1234))
        - 0.04478 * np.tanh(14.9159 * (x - 0.2769))
        - 0.0205 * np.tanh(30.4444 * (x - 0.6103))
    )
    return out


def nmc_ocp_chen2020_v(y: NDArray[np.float64]) -> NDArray[np.float64]:
    """NMC811 electrode OCP [V vs Li] at stoichiometry y (Chen et al. 2020)."""
    out: NDArray[np.float64] = (
        -0.8090 * y
        + 4.4875
        - 0.0428 * np.tanh(18.5138 * (y - 0.5542))
        - 17.7326 * np.tanh(15.7890 * (y - 0.3117))
        + 17.5842 * np.tanh(15.9308 * (y - 0.3120))
    )
    return out


def full_cell_ocv_v(soc: NDArray[np.float64], window: Mapping[str, float]) -> NDArray[np.float64]:
    """Full-cell OCV [V] at SoC fractions for the stoichiometry window x0, x100, y0, y100."""
    x = window["x0"] + soc * (window["x100"] - window["x0"])
    y = window["y0"] - soc * (window["y0"] - window["y100"])
    return nmc_ocp_chen2020_v(y) - graphite_ocp_chen2020_v(x)


def _resistance_table(
    soc: NDArray[np.float64],
    temp_c: NDArray[np.float64],
    r_ref_ohm: float,
    theta_k: float,
    shape: Mapping[str, float],
    t_ref_c: float,
) -> NDArray[np.float64]:
    soc_factor = 1.0 + shape["amplitude"] * np.exp(-soc / shape["decay_soc"])
    t_factor = np.exp(theta_k * (1.0 / (temp_c + _KELVIN) - 1.0 / (t_ref_c + _KELVIN)))
    out: NDArray[np.float64] = r_ref_ohm * soc_factor[:, None] * t_factor[None, :]
    return out


def apriori_model_error(spec: Mapping[str, Any], r0_ref_ohm: float) -> ModelErrorTerm:
    """The stated model-error term: a = ``base_mv`` per horizon × ``soc_factor`` over
    ``soc_grid`` × ``temp_factor`` over ``temp_grid_c``; with ``resistance_error``, b [Ω] =
    its ``reference_mohm`` per horizon × ``r0_ref_ohm`` / its ``reference_r0_ohm``, uniform
    over the same grid (each ``basis`` says where the numbers come from)."""
    soc_f = np.asarray(spec["soc_factor"], dtype=np.float64)
    temp_f = np.asarray(spec["temp_factor"], dtype=np.float64)
    soc_grid, temp_grid = spec["soc_grid"], spec["temp_grid_c"]
    tables = tuple(
        Table2D(soc_grid, temp_grid, 1e-3 * float(b) * np.outer(soc_f, temp_f))
        for b in spec["base_mv"]
    )
    method = "a priori (provenance.assumptions.voltage_margin): " + spec["basis"]
    resistance: tuple[Table2D, ...] = ()
    if "resistance_error" in spec:
        res = spec["resistance_error"]
        reference_r0_ohm = float(res["reference_r0_ohm"])
        if not reference_r0_ohm > 0.0:
            raise ValueError("voltage_margin.resistance_error.reference_r0_ohm must be > 0 "
                             f"[Ω], got {reference_r0_ohm:g}")
        ratio = float(r0_ref_ohm) / reference_r0_ohm
        resistance = tuple(
            Table2D(soc_grid, temp_grid,
                    np.full((soc_f.size, temp_f.size), 1e-3 * float(b) * ratio))
            for b in res["reference_mohm"]
        )
        method += " Current part (resistance_error): " + res["basis"]
    return ModelErrorTerm("a_priori", tuple(spec["horizons_s"]), tables, {"method": method},
                          resistance)


def build_apriori_parameters(
    assumptions: Mapping[str, Any], provenance: dict[str, Any]
) -> CellParameters:
    """CellParameters from an assumptions dict (keys documented in the shipped files)."""
    a = assumptions
    soc = np.asarray(a["soc_grid"], dtype=np.float64)
    temp = np.asarray(a["temp_grid_c"], dtype=np.float64)
    t_ref = float(a["reference_temp_c"])
    shape = a["resistance_soc_shape"]
    ocv = full_cell_ocv_v(soc, a["ocv_stoichiometry_window"])
    r0 = _resistance_table(soc, temp, a["r0_ref_ohm"], a["theta_r0_k"], shape, t_ref)
    n_rc = len(a["r_rc_ref_ohm"])
    r_rc = tuple(
        Table2D(soc, temp, _resistance_table(soc, temp, r, a["theta_rc_k"], shape, t_ref))
        for r in a["r_rc_ref_ohm"]
    )
    tau_rc = tuple(
        Table2D(soc, temp, np.full((soc.size, temp.size), float(tau))) for tau in a["tau_rc_s"]
    )
    return CellParameters(
        name=a["name"],
        chemistry=a["chemistry"],
        n_rc=n_rc,
        capacity_ah=Table1D([t_ref], [a["capacity_ah"]]),
        ocv_v=Table2D(soc, [t_ref], ocv.reshape(-1, 1)),
        r0_ohm=Table2D(soc, temp, r0),
        r_rc_ohm=r_rc,
        tau_rc_s=tau_rc,
        voltage_min_v=float(a["voltage_min_v"]),
        voltage_max_v=float(a["voltage_max_v"]),
        max_discharge_current_a=float(a["max_discharge_current_a"]),
        max_charge_current_a=float(a["max_charge_current_a"]),
        nominal_voltage_v=float(a["nominal_voltage_v"]),
        provenance={**provenance, "assumptions": dict(a)},
        voltage_margin=(
            apriori_model_error(a["voltage_margin"], a["r0_ref_ohm"])
            if "voltage_margin" in a else None
        ),
    )


def rebuilt_apriori_parameters(path: str | Path, date: str) -> CellParameters:
    """An a-priori cell file's parameters rebuilt from its own ``provenance.assumptions``, with
    ``provenance.date`` set to ``date`` (the rebuild's UTC date, ISO ``YYYY-MM-DD``);
    ``DataError`` with one line if the file is not an a-priori file or its assumptions do not
    build."""
    params = load_cell_parameters(path)
    provenance = dict(params.provenance)
    assumptions = provenance.pop("assumptions", None)
    if not isinstance(assumptions, dict):
        raise DataError(f"{path}: no provenance.assumptions (not an a-priori cell file)")
    provenance["date"] = date
    try:
        return build_apriori_parameters(assumptions, provenance)
    except KeyError as exc:
        raise DataError(f"{path}: provenance.assumptions: missing key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise DataError(f"{path}: provenance.assumptions cannot be built: {exc}") from None


def utc_date_today() -> str:
    """Today's date in UTC, ISO ``YYYY-MM-DD`` (the form of an a-priori file's
    ``provenance.date``)."""
    return _dt.datetime.now(_dt.UTC).date().isoformat()


#: The command, as its usage and every error of it name it.
PROG = "python -m sim_harness.identify.apriori"


def build_parser() -> argparse.ArgumentParser:
    """The command line: one or more a-priori cell files, each rebuilt in place."""
    parser = OneLineParser(
        prog=PROG,
        program=PROG,
        description=(
            "Rebuild a-priori cell parameter files in place from their own"
            " provenance.assumptions (the stated datasheet-level facts and assumptions, see"
            " docs/battery.md): the OCV, R0, RC and voltage-margin tables are recomputed and"
            " provenance.date is set to the rebuild's UTC date. Run it after editing a file's"
            " assumptions. Every file is checked and built before any is written; a fitted"
            " file (no provenance.assumptions) is refused."),
    )
    parser.add_argument("cell_files", nargs="+", metavar="CELL_FILE.json",
                        type=InputFile(".json", what="a-priori cell parameter file"),
                        help="an a-priori cell parameter file, e.g."
                             " config/cells/molicel_p50b.json")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim_harness.identify.apriori FILE...``: rebuild each file in place."""
    args = build_parser().parse_args(argv)
    date = utc_date_today()
    try:
        rebuilt = [(path, rebuilt_apriori_parameters(path, date)) for path in args.cell_files]
    except InputError as exc:
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for path, params in rebuilt:
        try:
            save_cell_parameters(params, path)
        except OSError as exc:
            print(f"{PROG}: error: {path}: cannot write ({exc.strerror})", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"rebuilt {path} from its provenance.assumptions (dated {date})")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
