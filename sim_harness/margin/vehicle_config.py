"""ET-17 longitudinal-model values from ``config/vehicles/et17_vehicle.toml`` as
:class:`controller.vehicle.params.VehicleParameters`."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from controller.cli_contract import read_text
from controller.errors import ConfigError
from controller.vehicle.params import VehicleParameters

#: (table, key) of each parameter in the TOML file
KEYS: dict[str, tuple[str, str]] = {
    "mass_kg": ("mass", "mass_with_driver_kg"),
    "rotating_mass_kg": ("mass", "rotating_mass_kg"),
    "road_load_a_n": ("tyres", "road_load_a_n"),
    "road_load_c_n_per_mps2": ("aero", "road_load_c_n_per_mps2"),
    "drive_efficiency": ("driveline", "drive_efficiency"),
    "regen_efficiency": ("driveline", "regen_efficiency"),
}


def load_vehicle_toml(path: str | Path) -> VehicleParameters:
    """Read the file; ConfigError one-liner naming a missing or bad key."""
    p = Path(path)
    try:
        data: dict[str, Any] = tomllib.loads(read_text(p, "vehicle file", ConfigError))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"vehicle file {p}: not TOML ({exc})") from None
    values: dict[str, float] = {}
    for field_name, (table, key) in KEYS.items():
        raw = data.get(table, {}).get(key) if isinstance(data.get(table), dict) else None
        if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
            raise ConfigError(f"vehicle file {p}: [{table}] {key} = {raw!r}, expected a number")
        values[field_name] = float(raw)
    name = str(data.get("vehicle", {}).get("name", p.stem))
    return VehicleParameters(
        name=name, mass_kg=values["mass_kg"], rotating_mass_kg=values["rotating_mass_kg"],
        road_load_a_n=values["road_load_a_n"], road_load_b_n_per_mps=0.0,
        road_load_c_n_per_mps2=values["road_load_c_n_per_mps2"],
        drive_efficiency=values["drive_efficiency"],
        regen_efficiency=values["regen_efficiency"],
        provenance={"source": str(p), "note": "ESTIMATES, see the file's comments"})
