"""Motor thermal parameters: a TOML parameter file (``config/motors/*.toml``) loaded and validated.

``load_motor_thermal_parameters`` accepts either the motor file itself or a vehicle config whose
``[motor]`` table names it with ``thermal_params`` (a path relative to the vehicle file); only that
table is read from a vehicle config, other tables are ignored.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from controller.config.loader import read_toml
from controller.config.typed import LEGACY_VERSION_KEY, VERSION_KEY, bounds, build, build_file
from controller.errors import ConfigError

FORMAT_VERSION = 1
#: The old ``format`` value of version 1, still read (with a note)
LEGACY_FORMAT = "powerctl.motor_thermal/1"
SYMMETRIES = ("half_tooth", "full_tooth")
#: How conduction through the layered winding/insulation is combined: "k_eq" = Quilici et al.
#: (2026), eq. 13 (arithmetic equivalent conductivity) everywhere; "series" = eq. 13 along the
#: layers, the nylon as a series layer (eq. 12 per layer) across them.
LAYER_CONDUCTION = ("k_eq", "series")
MATERIALS = ("copper", "insulation", "aluminium", "iron")


@dataclass(frozen=True)
class Material:
    """Conductivity [W/(m K)], specific heat [J/(kg K)], density [kg/m^3] and its source."""

    k_w_mk: float = field(metadata=bounds(1e-3, 1e4))
    cp_j_kgk: float = field(metadata=bounds(1.0, 1e5))
    density_kg_m3: float = field(metadata=bounds(1.0, 3e4))
    density_source: str = field(metadata=bounds(nonempty=True))


_LENGTH_M = bounds(1e-5, 1.0)


@dataclass(frozen=True)
class ToothGeometry:
    """Quilici et al. (2026), 'Motor geometric properties' in metres (+ hub inner radius, an
    assumption)."""

    winding_thickness_m: float = field(metadata=_LENGTH_M)
    insulation_thickness_m: float = field(metadata=_LENGTH_M)
    hub_axial_length_m: float = field(metadata=_LENGTH_M)
    tooth_axial_length_m: float = field(metadata=_LENGTH_M)
    outer_radius_m: float = field(metadata=_LENGTH_M)
    inner_radius_m: float = field(metadata=_LENGTH_M)
    tooth_gap_m: float = field(metadata=_LENGTH_M)
    cooling_pipe_diameter_m: float = field(metadata=_LENGTH_M)
    pipe_to_winding_distance_m: float = field(metadata=_LENGTH_M)
    hub_inner_radius_m: float = field(metadata=_LENGTH_M)


@dataclass(frozen=True)
class CurrentConversion:
    """Inverter AC current (peak, DTI "Apk") to the RMS current that heats the copper."""

    peak_to_rms: float = field(metadata=bounds(0.1, 1.0))
    pwm_ripple_factor: float = field(metadata=bounds(1.0, 2.0))

    @property
    def factor(self) -> float:
        """I_rms / I_pk."""
        return self.peak_to_rms * self.pwm_ripple_factor

    def rms_from_peak_a(self, i_peak_a: float) -> float:
        """I_rms [A] = |I_pk| * peak_to_rms * pwm_ripple_factor."""
        return abs(i_peak_a) * self.peak_to_rms * self.pwm_ripple_factor


@dataclass(frozen=True)
class Calibration:
    """Dimensionless calibration factors (defaults = the a priori model, uncalibrated).

    ``convection_scale`` multiplies h, ``capacitance_scale`` every heat capacity;
    ``contact_scale`` ADDS ``contact_scale × contact_typical_m2k_w`` of stator–hub contact
    resistance to the a priori ``contact_resistance_m2k_w`` (0 = no extra resistance).
    """

    convection_scale: float = field(default=1.0, metadata=bounds(1e-3, 1e3))
    contact_scale: float = field(default=0.0, metadata=bounds(0.0, 1e3))
    capacitance_scale: float = field(default=1.0, metadata=bounds(1e-3, 1e3))


@dataclass(frozen=True)
class LossParameters:
    """Whole-motor losses beyond copper and the ambient path (``[losses]``, ``[ambient]``).

    Defaults = the copper-only model of Quilici et al. (2026). ``k_h_w_per_hz`` [W/Hz],
    ``k_e_w_per_hz2`` [W/Hz²]: iron loss k_h f + k_e f², f = pole_pairs |n| / 60; ``k_ac_per_hz2``
    [1/Hz²]: copper loss × (1 + k_ac f²); ``ambient_conductance_w_k`` [W/K] from ``ambient_node`` to
    an ambient at ``ambient_temp_c`` [°C] (used when the caller gives no ambient temperature).
    """

    pole_pairs: int = 0
    k_h_w_per_hz: float = 0.0
    k_e_w_per_hz2: float = 0.0
    k_ac_per_hz2: float = 0.0
    ambient_conductance_w_k: float = 0.0
    ambient_temp_c: float = 25.0
    ambient_node: str = "winding_outer"
    source: str = ""


@dataclass(frozen=True)
class MotorThermalParameters:
    """Everything the tooth network is derived from, with the file it came from."""

    motor: str
    source_path: str
    source_sha256: str
    n_teeth: int
    symmetry: str
    winding_sections: int
    sensor_node: str
    n_phases: int
    t_max_c: float
    phase_resistance_ohm: float
    resistance_ref_temp_c: float
    alpha_per_k: float
    current: CurrentConversion
    copper: Material
    insulation: Material
    aluminium: Material
    iron: Material
    coolant_h_w_m2k: float
    contact_resistance_m2k_w: float
    contact_typical_m2k_w: float
    geometry: ToothGeometry
    calibration: Calibration
    layer_conduction: str = "k_eq"
    losses: LossParameters = LossParameters()

    @property
    def contact_total_m2k_w(self) -> float:
        """Stator–hub contact resistance used [m² K/W]: a priori + calibrated extra."""
        return (
            self.contact_resistance_m2k_w
            + self.calibration.contact_scale * self.contact_typical_m2k_w
        )

    def with_calibration(self, calibration: Calibration) -> MotorThermalParameters:
        """A copy with other calibration multipliers."""
        return replace(self, calibration=calibration)


# ----------------------------------------------------------------------------- the file's tables
@dataclass(frozen=True)
class _NetworkTable:
    n_teeth: int = field(metadata=bounds(1, 1000))
    symmetry: str = field(metadata=bounds(choices=SYMMETRIES))
    winding_sections: int = field(metadata=bounds(2, 8))
    sensor_node: str = field(metadata=bounds(nonempty=True))
    n_phases: int = field(metadata=bounds(1, 12))
    layer_conduction: str = field(default="k_eq", metadata=bounds(choices=LAYER_CONDUCTION))


@dataclass(frozen=True)
class _LimitsTable:
    t_max_c: float = field(metadata=bounds(0.0, 300.0))


@dataclass(frozen=True)
class _ElectricalTable:
    phase_resistance_ohm: float = field(metadata=bounds(1e-6, 10.0))
    resistance_ref_temp_c: float = field(metadata=bounds(-50.0, 200.0))
    alpha_per_k: float = field(metadata=bounds(0.0, 0.01))


@dataclass(frozen=True)
class _MaterialsTable:
    copper: Material
    insulation: Material
    aluminium: Material
    iron: Material


@dataclass(frozen=True)
class _CoolantTable:
    h_w_m2k: float = field(metadata=bounds(1.0, 1e6))
    #: documentation only: the coolant is an imposed boundary
    cp_j_kgk: float | None = field(default=None, metadata=bounds(1.0, 1e5))


@dataclass(frozen=True)
class _InterfaceTable:
    contact_resistance_m2k_w: float = field(metadata=bounds(0.0, 1.0))
    contact_typical_m2k_w: float = field(metadata=bounds(1e-7, 1.0))
    contact_source: str = ""


@dataclass(frozen=True)
class _LossesTable:
    pole_pairs: int = field(default=0, metadata=bounds(1, 100))
    k_h_w_per_hz: float = field(default=0.0, metadata=bounds(0.0, 1e3))
    k_e_w_per_hz2: float = field(default=0.0, metadata=bounds(0.0, 10.0))
    k_ac_per_hz2: float = field(default=0.0, metadata=bounds(0.0, 1e-2))
    source: str = ""


@dataclass(frozen=True)
class _AmbientTable:
    conductance_w_k: float = field(default=0.0, metadata=bounds(0.0, 1e4))
    temp_c: float | None = field(default=None, metadata=bounds(-60.0, 100.0))
    node: str = field(default="winding_outer", metadata=bounds(nonempty=True))


@dataclass(frozen=True)
class _CalibrationTable(Calibration):
    """``[calibration]``: the factors and the record of the fit that produced them."""

    fitted_method: str = ""
    #: the log file(s) fitted on: one path or a list
    fitted_from: str | tuple[str, ...] = ""
    fitted_data_sha256: str | tuple[str, ...] = ""
    fitted_target_node: str = ""
    max_abs_error_before_c: float | None = None
    max_abs_error_after_c: float | None = None
    rmse_before_c: float | None = None
    rmse_after_c: float | None = None
    validation_rmse_k: float | None = None


@dataclass(frozen=True)
class _MotorFile:
    """A motor thermal file (``format_version`` 1), table by table."""

    motor: str = field(metadata=bounds(nonempty=True))
    network: _NetworkTable
    limits: _LimitsTable
    electrical: _ElectricalTable
    current: CurrentConversion
    materials: _MaterialsTable
    coolant: _CoolantTable
    interface: _InterfaceTable
    geometry: ToothGeometry
    provenance: dict[str, Any] = field(default_factory=dict)
    calibration: _CalibrationTable = _CalibrationTable()
    losses: _LossesTable = _LossesTable()
    ambient: _AmbientTable = _AmbientTable()


@dataclass(frozen=True)
class _VehicleMotorOverrides:
    """The keys of a vehicle config's ``[motor]`` table that override the motor file."""

    t_max_c: float | None = field(default=None, metadata=bounds(0.0, 300.0))
    pole_pairs: int | None = field(default=None, metadata=bounds(1, 100))


def _read_toml(path: Path) -> tuple[dict[str, Any], bytes]:
    return read_toml(path, "motor thermal TOML file")


def resolve_motor_file(path: str | Path) -> tuple[Path, dict[str, Any]]:
    """(motor parameter file, the vehicle config's [motor] table or {}) for either file kind."""
    p = Path(path)
    data, _ = _read_toml(p)
    if VERSION_KEY in data or LEGACY_VERSION_KEY in data:
        return p, {}
    motor = data.get("motor")
    if not isinstance(motor, dict) or not isinstance(motor.get("thermal_params"), str):
        raise ConfigError(
            f"{p}: neither a motor thermal file (key '{VERSION_KEY}') nor a vehicle config with "
            '[motor] thermal_params = "motors/<file>.toml"'
        )
    return (p.parent / motor["thermal_params"]), motor


def load_motor_thermal_parameters(path: str | Path) -> MotorThermalParameters:
    """Load and validate a motor thermal file, or the one a vehicle config's [motor] table names.

    A vehicle config's ``[motor] t_max_c`` overrides the motor file's ``[limits] t_max_c``.
    """
    motor_path, vehicle_motor = resolve_motor_file(path)
    data, raw = _read_toml(motor_path)
    src = str(motor_path)
    f = build_file(_MotorFile, data, src, FORMAT_VERSION, legacy=(LEGACY_FORMAT,))
    overrides = build(
        _VehicleMotorOverrides,
        {k: vehicle_motor[k] for k in ("t_max_c", "pole_pairs") if k in vehicle_motor},
        str(path),
        "motor",
    )
    _check_geometry(f.geometry, src)
    return MotorThermalParameters(
        motor=f.motor,
        source_path=src,
        source_sha256=hashlib.sha256(raw).hexdigest(),
        n_teeth=f.network.n_teeth,
        symmetry=f.network.symmetry,
        winding_sections=f.network.winding_sections,
        sensor_node=f.network.sensor_node,
        n_phases=f.network.n_phases,
        t_max_c=f.limits.t_max_c if overrides.t_max_c is None else overrides.t_max_c,
        phase_resistance_ohm=f.electrical.phase_resistance_ohm,
        resistance_ref_temp_c=f.electrical.resistance_ref_temp_c,
        alpha_per_k=f.electrical.alpha_per_k,
        current=f.current,
        copper=f.materials.copper,
        insulation=f.materials.insulation,
        aluminium=f.materials.aluminium,
        iron=f.materials.iron,
        coolant_h_w_m2k=f.coolant.h_w_m2k,
        contact_resistance_m2k_w=f.interface.contact_resistance_m2k_w,
        contact_typical_m2k_w=f.interface.contact_typical_m2k_w,
        geometry=f.geometry,
        calibration=Calibration(
            f.calibration.convection_scale,
            f.calibration.contact_scale,
            f.calibration.capacitance_scale,
        ),
        layer_conduction=f.network.layer_conduction,
        losses=_losses(f, overrides, src, str(path)),
    )


def _check_geometry(geometry: ToothGeometry, src: str) -> None:
    if not geometry.hub_inner_radius_m < geometry.inner_radius_m < geometry.outer_radius_m:
        raise ConfigError(
            f"{src}: geometry needs hub_inner_radius_m < inner_radius_m < outer_radius_m"
        )
    pipe_inner_m = (
        geometry.inner_radius_m
        - geometry.pipe_to_winding_distance_m
        - geometry.cooling_pipe_diameter_m
    )
    if pipe_inner_m <= geometry.hub_inner_radius_m:
        raise ConfigError(f"{src}: geometry: the cooling pipe does not fit inside the hub")


def _losses(
    f: _MotorFile, overrides: _VehicleMotorOverrides, src: str, vehicle_src: str
) -> LossParameters:
    """``[losses]`` and ``[ambient]`` of a motor file with their checks across keys."""
    lt, at = f.losses, f.ambient
    pole_pairs = lt.pole_pairs
    if overrides.pole_pairs is not None:
        if pole_pairs and overrides.pole_pairs != pole_pairs:
            raise ConfigError(
                f"{vehicle_src}: motor.pole_pairs = {overrides.pole_pairs} but {src} has "
                f"losses.pole_pairs = {pole_pairs} (expected the same motor)"
            )
        pole_pairs = overrides.pole_pairs
    if max(lt.k_h_w_per_hz, lt.k_e_w_per_hz2, lt.k_ac_per_hz2) > 0.0 and pole_pairs == 0:
        raise ConfigError(
            f"{src}: missing key losses.pole_pairs (expected an integer >= 1 for the speed-"
            "dependent losses)"
        )
    if at.conductance_w_k > 0.0 and at.temp_c is None:
        raise ConfigError(
            f"{src}: missing key ambient.temp_c (expected the ambient temperature in °C used "
            "when none is measured)"
        )
    return LossParameters(
        pole_pairs=pole_pairs,
        k_h_w_per_hz=lt.k_h_w_per_hz,
        k_e_w_per_hz2=lt.k_e_w_per_hz2,
        k_ac_per_hz2=lt.k_ac_per_hz2,
        ambient_conductance_w_k=at.conductance_w_k,
        ambient_temp_c=25.0 if at.temp_c is None else at.temp_c,
        ambient_node=at.node,
        source=lt.source,
    )
