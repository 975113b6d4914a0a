"""Cell parameters of the n-RC equivalent-circuit model and their versioned JSON file format.

File format (``format_version`` 1), all at CELL level, SI units, SoC as a fraction 0..1::

    {"format_version": 1, "name": ..., "chemistry": ..., "n_rc": 1 | 2 | 3,
     "capacity_ah": {"temp_grid_c": [...], "values": [...]},
     "ocv_v" | "r0_ohm": {"soc_grid": [...], "temp_grid_c": [...], "values": [[...], ...]},
     "r_rc_ohm": [table, ...], "tau_rc_s": [table, ...],          # n_rc tables each
     "voltage_min_v", "voltage_max_v", "max_discharge_current_a", "max_charge_current_a",
     "nominal_voltage_v": optional number,
     "voltage_margin": optional model-error term of the limits' voltage margin
                       (voltage_margin.py),
     "extensions": optional {hysteresis_v, hysteresis_rate, charge_r0_ratio, ct_voltage_v,
                             ct_rc_branches, current_gain, current_offset_a,
                             charge_r0_ratio_empty, charge_r0_ramp_soc, current_lag_s,
                             surface_drop_s, surface_tau_s, surface_activation_k}
                   (extensions.py),
     "provenance": {"source": str, "method": str, ...}}

``values`` rows follow ``soc_grid``, columns follow ``temp_grid_c``. The loader is strict: unknown
or missing keys, wrong shapes, non-increasing grids, SoC grids outside 0..1, non-positive
R/τ/capacity or a decreasing OCV give a one-line ``DataError`` naming the file and the key.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.battery.extensions import CellExtensions
from controller.battery.tables import Table1D, Table2D
from controller.battery.voltage_margin import ModelErrorTerm
from controller.cli_contract import read_text, write_text_atomic
from controller.config.typed import bounds, build_file
from controller.errors import DataError

FORMAT_VERSION = 1


class ParameterError(DataError, ValueError):
    """Invalid parameter set; ``key`` names the offending entry (e.g. ``r_rc_ohm[1].values``)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"key '{key}': {message}")
        self.key = key
        self.detail = message


@dataclass(frozen=True)
class CellParameters:
    """n-RC ECM parameters of one cell (discharge current positive, SoC fraction, °C, s)."""

    name: str
    chemistry: str
    n_rc: int = field(metadata=bounds(choices=(1, 2, 3)))
    capacity_ah: Table1D
    ocv_v: Table2D
    r0_ohm: Table2D
    r_rc_ohm: tuple[Table2D, ...]
    tau_rc_s: tuple[Table2D, ...]
    voltage_min_v: float = field(metadata=bounds(0.0, min_exclusive=True))
    voltage_max_v: float = field(metadata=bounds(0.0, min_exclusive=True))
    max_discharge_current_a: float = field(metadata=bounds(0.0, min_exclusive=True))
    max_charge_current_a: float = field(metadata=bounds(0.0, min_exclusive=True))
    provenance: dict[str, Any]
    nominal_voltage_v: float | None = field(
        default=None, metadata=bounds(0.0, min_exclusive=True)
    )
    extensions: CellExtensions | None = None
    #: σ_model of the limits' voltage margin; None: no model-error term (SoC term only)
    voltage_margin: ModelErrorTerm | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "r_rc_ohm", tuple(self.r_rc_ohm))
        object.__setattr__(self, "tau_rc_s", tuple(self.tau_rc_s))
        _validate(self)


def _positive_table(table: Table1D | Table2D, key: str) -> None:
    if not np.all(table.values > 0.0):
        bad = float(table.values[~(table.values > 0.0)][0])
        raise ParameterError(f"{key}.values", f"must all be > 0, found {bad!r}")


def _soc_range(table: Table2D, key: str) -> None:
    g = table.soc_grid
    if g[0] < 0.0 or g[-1] > 1.0:
        raise ParameterError(
            f"{key}.soc_grid",
            f"SoC is a fraction 0..1, got range [{g[0]!r}, {g[-1]!r}] (percent given?)",
        )


def _number(value: Any, key: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ParameterError(key, f"must be a finite number, got {value!r}")
    if positive and not value > 0.0:
        raise ParameterError(key, f"must be > 0, got {value!r}")
    return float(value)


def _validate(p: CellParameters) -> None:
    """Checks across fields (the file's types and ranges come from the field metadata)."""
    _check_identity(p)
    _check_tables(p)
    _check_limits(p)


def _check_identity(p: CellParameters) -> None:
    for key in ("name", "chemistry"):
        value = getattr(p, key)
        if not isinstance(value, str) or not value.strip():
            raise ParameterError(key, "must be a non-empty string")
    if isinstance(p.n_rc, bool) or p.n_rc not in (1, 2, 3):
        raise ParameterError("n_rc", f"must be 1, 2 or 3, got {p.n_rc!r}")
    if p.extensions is not None and not isinstance(p.extensions, CellExtensions):
        raise ParameterError("extensions", "must be a CellExtensions object")
    if p.voltage_margin is not None and not isinstance(p.voltage_margin, ModelErrorTerm):
        raise ParameterError("voltage_margin", "must be a ModelErrorTerm object")
    if p.extensions is not None and p.extensions.ct_rc_branches > p.n_rc:
        raise ParameterError("extensions.ct_rc_branches",
                             f"must be ≤ n_rc = {p.n_rc}, got {p.extensions.ct_rc_branches}")
    prov = p.provenance
    if not isinstance(prov, dict):
        raise ParameterError("provenance", "must be an object")
    for key in ("source", "method"):
        if not isinstance(prov.get(key), str) or not prov[key].strip():
            raise ParameterError(f"provenance.{key}", "must be a non-empty string")


def _check_tables(p: CellParameters) -> None:
    if not isinstance(p.capacity_ah, Table1D):
        raise ParameterError("capacity_ah", "must be a Table1D over temperature")
    _positive_table(p.capacity_ah, "capacity_ah")
    soc_tables: list[tuple[str, Any]] = [("ocv_v", p.ocv_v), ("r0_ohm", p.r0_ohm)]
    for key, tables in (("r_rc_ohm", p.r_rc_ohm), ("tau_rc_s", p.tau_rc_s)):
        if len(tables) != p.n_rc:
            raise ParameterError(key, f"must hold n_rc = {p.n_rc} tables, got {len(tables)}")
        soc_tables += [(f"{key}[{k}]", t) for k, t in enumerate(tables)]
    for key, table in soc_tables:
        if not isinstance(table, Table2D):
            raise ParameterError(key, "must be a Table2D over SoC × temperature")
        _soc_range(table, key)
        _positive_table(table, key)
    if p.ocv_v.soc_grid.size > 1 and not np.all(np.diff(p.ocv_v.values, axis=0) >= 0.0):
        raise ParameterError("ocv_v.values", "OCV must not decrease with SoC in any column")


def _check_limits(p: CellParameters) -> None:
    vmin = _number(p.voltage_min_v, "voltage_min_v", positive=True)
    vmax = _number(p.voltage_max_v, "voltage_max_v", positive=True)
    if not vmin < vmax:
        raise ParameterError("voltage_max_v", f"must exceed voltage_min_v ({vmin} V), got {vmax}")
    _number(p.max_discharge_current_a, "max_discharge_current_a", positive=True)
    _number(p.max_charge_current_a, "max_charge_current_a", positive=True)
    if p.nominal_voltage_v is not None:
        vnom = _number(p.nominal_voltage_v, "nominal_voltage_v", positive=True)
        if not vmin <= vnom <= vmax:
            raise ParameterError("nominal_voltage_v", f"must lie in [{vmin}, {vmax}] V")


def parameters_to_dict(params: CellParameters) -> dict[str, Any]:
    """JSON-ready dict in the ``format_version`` 1 layout."""
    out: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "name": params.name,
        "chemistry": params.chemistry,
        "n_rc": params.n_rc,
        "voltage_min_v": params.voltage_min_v,
        "voltage_max_v": params.voltage_max_v,
        "max_discharge_current_a": params.max_discharge_current_a,
        "max_charge_current_a": params.max_charge_current_a,
    }
    if params.nominal_voltage_v is not None:
        out["nominal_voltage_v"] = params.nominal_voltage_v
    out["capacity_ah"] = params.capacity_ah.to_dict()
    out["ocv_v"] = params.ocv_v.to_dict()
    out["r0_ohm"] = params.r0_ohm.to_dict()
    out["r_rc_ohm"] = [t.to_dict() for t in params.r_rc_ohm]
    out["tau_rc_s"] = [t.to_dict() for t in params.tau_rc_s]
    if params.extensions is not None:
        out["extensions"] = params.extensions.to_dict()
    if params.voltage_margin is not None:
        out["voltage_margin"] = params.voltage_margin.to_dict()
    out["provenance"] = params.provenance
    return out


def parameters_from_dict(data: Any, source: str = "cell parameters") -> CellParameters:
    """Inverse of ``parameters_to_dict``; ``DataError`` one-liner naming ``source`` and the key."""
    return build_file(CellParameters, data, source, FORMAT_VERSION, error=DataError)


def load_cell_parameters(path: str | Path) -> CellParameters:
    """Read a JSON parameter file; any problem → ``DataError`` one-liner naming file and key."""
    p = Path(path)
    text = read_text(p, "cell parameter file", DataError)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(
            f"{p}: not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})"
        ) from None
    return parameters_from_dict(data, str(p))


def save_cell_parameters(params: CellParameters, path: str | Path) -> None:
    """Write ``params`` as JSON (format_version 1); floats round-trip exactly."""
    write_text_atomic(path, _pretty(parameters_to_dict(params), 0) + "\n")


def _pretty(obj: Any, level: int) -> str:
    """JSON with objects one key per line and lists of scalars on one line (diff-friendly)."""
    pad = " " * (level + 1)
    if isinstance(obj, dict) and obj:
        items = [f"{pad}{json.dumps(str(k))}: {_pretty(v, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * level + "}"
    if isinstance(obj, list) and any(isinstance(v, dict | list) for v in obj):
        items = [f"{pad}{_pretty(v, level + 1)}" for v in obj]
        return "[\n" + ",\n".join(items) + "\n" + " " * level + "]"
    return json.dumps(obj, allow_nan=False)
