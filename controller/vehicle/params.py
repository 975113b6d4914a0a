"""Vehicle-model parameters (SI units) and their JSON file format with provenance.

The fields are those of Falai et al. (2022), eq. 16–18 (m, m_r, A, B, C, η_b2r) plus the effects the
flat-road model lacks, each switched off by its neutral value (the baseline of Falai et al. 2022):
grade (``use_grade``), auxiliary load (``use_aux``, ``aux_base_power_w``), a separate regeneration
efficiency (``regen_efficiency``; ``None`` applies η_b2r to both signs as eq. 18 literally does) and
a temperature-dependent road load (``rolling_temp_coeff_per_k``, ``air_density_temperature``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from controller.cli_contract import read_text, write_text_atomic
from controller.config.typed import bounds, build_file
from controller.errors import DataError

FORMAT_VERSION = 1
GRAVITY_MPS2 = 9.80665
KELVIN_OFFSET = 273.15
#: η of the drive (and of regeneration): 0 < η ≤ 1.5 (above 1 only as a fitted lumped factor)
_EFFICIENCY = bounds(0.0, 1.5, min_exclusive=True)


@dataclass(frozen=True)
class VehicleParameters:
    """Parameters of (m + m_r) v dv/dt = P_wheel − v (A + B v + C v²) − m g sin(α) v."""

    name: str
    mass_kg: float = field(metadata=bounds(0.0, min_exclusive=True))
    rotating_mass_kg: float = field(metadata=bounds(0.0))
    road_load_a_n: float
    road_load_b_n_per_mps: float
    road_load_c_n_per_mps2: float
    drive_efficiency: float = field(metadata=_EFFICIENCY)
    regen_efficiency: float | None = field(default=None, metadata=_EFFICIENCY)
    aux_base_power_w: float = 0.0
    use_grade: bool = False
    use_aux: bool = False
    reference_temp_c: float = 20.0
    rolling_temp_coeff_per_k: float = 0.0
    air_density_temperature: bool = False
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        positive = {
            "mass_kg": self.mass_kg,
            "drive_efficiency": self.drive_efficiency,
        }
        for key, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise DataError(
                    f"vehicle parameters: {key} = {value!r}, expected a positive number")
        if not 0.0 < self.drive_efficiency <= 1.5:
            raise DataError(
                f"vehicle parameters: drive_efficiency = {self.drive_efficiency}, "
                "expected 0 < η ≤ 1.5"
            )
        if self.regen_efficiency is not None and not 0.0 < self.regen_efficiency <= 1.5:
            raise DataError(
                f"vehicle parameters: regen_efficiency = {self.regen_efficiency}, "
                "expected 0 < η ≤ 1.5 or null"
            )
        for key in ("rotating_mass_kg", "road_load_a_n", "road_load_b_n_per_mps",
                    "road_load_c_n_per_mps2", "aux_base_power_w", "reference_temp_c",
                    "rolling_temp_coeff_per_k"):
            value = getattr(self, key)
            if not math.isfinite(value):
                raise DataError(f"vehicle parameters: {key} = {value!r}, expected a finite number")
        if self.rotating_mass_kg < 0.0:
            raise DataError(
                f"vehicle parameters: rotating_mass_kg = {self.rotating_mass_kg}, expected ≥ 0"
            )

    @property
    def equivalent_mass_kg(self) -> float:
        """m + m_r [kg]."""
        return self.mass_kg + self.rotating_mass_kg

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict including ``format_version``."""
        out = asdict(self)
        out["format_version"] = FORMAT_VERSION
        return out

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str = "vehicle parameters"
    ) -> VehicleParameters:
        """Build from a dict (as written by :meth:`to_dict`); DataError one-liner on bad content."""
        return build_file(cls, data, source, FORMAT_VERSION, error=DataError)


def load_vehicle_parameters(path: str | Path) -> VehicleParameters:
    """Read a vehicle parameter JSON file (DataError one-liner when missing or malformed)."""
    p = Path(path)
    text = read_text(p, "vehicle parameter file", DataError)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(
            f"vehicle parameter file {p}: not JSON ({exc.msg}, line {exc.lineno})") from None
    return VehicleParameters.from_dict(data, source=str(p))


def save_vehicle_parameters(params: VehicleParameters, path: str | Path) -> None:
    """Write ``params`` as indented JSON."""
    write_text_atomic(path, json.dumps(params.to_dict(), indent=2) + "\n")
