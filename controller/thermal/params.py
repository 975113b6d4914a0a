"""Motor thermal parameters: a TOML parameter file (``config/motors/*.toml``) loaded and validated.

``load_motor_thermal_parameters`` accepts either the motor file itself or a vehicle config whose
``[motor]`` table names it with ``thermal_params`` (a path relative to the vehicle file); only that
table is read from a vehicle config, other tables are ignored.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from controller.config.loader import read_toml
from controller.errors import ConfigError

FORMAT = "powerctl.motor_thermal/1"
SYMMETRIES = ("half_tooth", "full_tooth")
#: How conduction through the layered winding/insulation is combined: "k_eq" = Quilici et al.
#: (2026), eq. 13 (arithmetic equivalent conductivity) everywhere; "series" = eq. 13 along the
#: layers, the nylon as a series layer (eq. 12 per layer) across them.
LAYER_CONDUCTION = ("k_eq", "series")
MATERIALS = ("copper", "insulation", "aluminium", "iron")


@dataclass(frozen=True)
class Material:
    """Conductivity [W/(m K)], specific heat [J/(kg K)], density [kg/m^3] and its source."""

    k_w_mk: float
    cp_j_kgk: float
    density_kg_m3: float
    density_source: str


@dataclass(frozen=True)
class ToothGeometry:
    """Quilici et al. (2026), 'Motor geometric properties' in metres (+ hub inner radius, an
    assumption)."""

    winding_thickness_m: float
    insulation_thickness_m: float
    hub_axial_length_m: float
    tooth_axial_length_m: float
    outer_radius_m: float
    inner_radius_m: float
    tooth_gap_m: float
    cooling_pipe_diameter_m: float
    pipe_to_winding_distance_m: float
    hub_inner_radius_m: float


@dataclass(frozen=True)
class CurrentConversion:
    """Inverter AC current (peak, DTI "Apk") to the RMS current that heats the copper."""

    peak_to_rms: float
    pwm_ripple_factor: float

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

    convection_scale: float = 1.0
    contact_scale: float = 0.0
    capacitance_scale: float = 1.0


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


def _table(data: dict[str, Any], key: str, src: str) -> dict[str, Any]:
    value = data.get(key)
    if not isinstance(value, dict):
        raise ConfigError(f"{src}: missing table [{key}] (expected a TOML table)")
    return value


def _num(table: dict[str, Any], key: str, src: str, lo: float, hi: float, where: str) -> float:
    if key not in table:
        raise ConfigError(
            f"{src}: missing key {where}.{key} (expected a number in [{lo:g}, {hi:g}])"
        )
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{src}: {where}.{key} = {value!r} is not a finite number")
    if not lo <= float(value) <= hi:
        raise ConfigError(f"{src}: {where}.{key} = {value!r} is outside [{lo:g}, {hi:g}]")
    return float(value)


def _int(table: dict[str, Any], key: str, src: str, lo: int, hi: int, where: str) -> int:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{src}: {where}.{key} = {value!r} (expected an integer in [{lo}, {hi}])")
    return value


def _str(table: dict[str, Any], key: str, src: str, where: str) -> str:
    value = table.get(key)
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{src}: {where}.{key} = {value!r} (expected a non-empty string)")
    return value


def _read_toml(path: Path) -> tuple[dict[str, Any], bytes]:
    return read_toml(path, "motor thermal TOML file")


def resolve_motor_file(path: str | Path) -> tuple[Path, dict[str, Any]]:
    """(motor parameter file, the vehicle config's [motor] table or {}) for either file kind."""
    p = Path(path)
    data, _ = _read_toml(p)
    if "format" in data:
        return p, {}
    motor = data.get("motor")
    if not isinstance(motor, dict) or not isinstance(motor.get("thermal_params"), str):
        raise ConfigError(
            f"{p}: neither a motor thermal file (key 'format') nor a vehicle config with "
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
    if data.get("format") != FORMAT:
        raise ConfigError(f"{src}: format = {data.get('format')!r} (expected {FORMAT!r})")
    net = _table(data, "network", src)
    symmetry = _str(net, "symmetry", src, "network")
    if symmetry not in SYMMETRIES:
        raise ConfigError(f"{src}: network.symmetry = {symmetry!r} (expected one of {SYMMETRIES})")
    elec = _table(data, "electrical", src)
    cur = _table(data, "current", src)
    mats = _table(data, "materials", src)
    materials: dict[str, Material] = {}
    for name in MATERIALS:
        m = _table(mats, name, src)
        where = f"materials.{name}"
        materials[name] = Material(
            k_w_mk=_num(m, "k_w_mk", src, 1e-3, 1e4, where),
            cp_j_kgk=_num(m, "cp_j_kgk", src, 1.0, 1e5, where),
            density_kg_m3=_num(m, "density_kg_m3", src, 1.0, 3e4, where),
            density_source=_str(m, "density_source", src, where),
        )
    geo = _table(data, "geometry", src)
    g = {k: _num(geo, k, src, 1e-5, 1.0, "geometry") for k in ToothGeometry.__dataclass_fields__}
    geometry = ToothGeometry(**g)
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
    cal = data.get("calibration", {})
    if not isinstance(cal, dict):
        raise ConfigError(f"{src}: [calibration] must be a table")
    defaults = Calibration()
    calibration = Calibration(
        **{
            k: (
                _num(cal, k, src, 0.0 if k == "contact_scale" else 1e-3, 1e3, "calibration")
                if k in cal
                else getattr(defaults, k)
            )
            for k in Calibration.__dataclass_fields__
        }
    )
    layer = net.get("layer_conduction", "k_eq")
    if layer not in LAYER_CONDUCTION:
        raise ConfigError(
            f"{src}: network.layer_conduction = {layer!r} (expected one of {LAYER_CONDUCTION})"
        )
    t_max_c = _num(_table(data, "limits", src), "t_max_c", src, 0.0, 300.0, "limits")
    if "t_max_c" in vehicle_motor:
        t_max_c = _num(vehicle_motor, "t_max_c", str(path), 0.0, 300.0, "motor")
    iface = _table(data, "interface", src)
    losses = _losses(data, vehicle_motor, src, str(path))
    params = MotorThermalParameters(
        motor=_str(data, "motor", src, "<top>"),
        source_path=src,
        source_sha256=hashlib.sha256(raw).hexdigest(),
        n_teeth=_int(net, "n_teeth", src, 1, 1000, "network"),
        symmetry=symmetry,
        winding_sections=_int(net, "winding_sections", src, 2, 8, "network"),
        sensor_node=_str(net, "sensor_node", src, "network"),
        n_phases=_int(net, "n_phases", src, 1, 12, "network"),
        t_max_c=t_max_c,
        phase_resistance_ohm=_num(elec, "phase_resistance_ohm", src, 1e-6, 10.0, "electrical"),
        resistance_ref_temp_c=_num(elec, "resistance_ref_temp_c", src, -50.0, 200.0, "electrical"),
        alpha_per_k=_num(elec, "alpha_per_k", src, 0.0, 0.01, "electrical"),
        current=CurrentConversion(
            peak_to_rms=_num(cur, "peak_to_rms", src, 0.1, 1.0, "current"),
            pwm_ripple_factor=_num(cur, "pwm_ripple_factor", src, 1.0, 2.0, "current"),
        ),
        copper=materials["copper"],
        insulation=materials["insulation"],
        aluminium=materials["aluminium"],
        iron=materials["iron"],
        coolant_h_w_m2k=_num(_table(data, "coolant", src), "h_w_m2k", src, 1.0, 1e6, "coolant"),
        contact_resistance_m2k_w=_num(
            iface, "contact_resistance_m2k_w", src, 0.0, 1.0, "interface"
        ),
        contact_typical_m2k_w=_num(iface, "contact_typical_m2k_w", src, 1e-7, 1.0, "interface"),
        geometry=geometry,
        calibration=calibration,
        layer_conduction=layer,
        losses=losses,
    )
    return params


def _losses(
    data: dict[str, Any], vehicle_motor: dict[str, Any], src: str, vehicle_src: str
) -> LossParameters:
    """``[losses]`` and ``[ambient]`` of a motor file (both optional; absent keys = 0)."""
    lt = data.get("losses", {})
    at = data.get("ambient", {})
    if not isinstance(lt, dict) or not isinstance(at, dict):
        raise ConfigError(f"{src}: [losses] and [ambient] must be TOML tables")
    k = {
        key: (_num(lt, key, src, 0.0, hi, "losses") if key in lt else 0.0)
        for key, hi in (("k_h_w_per_hz", 1e3), ("k_e_w_per_hz2", 10.0), ("k_ac_per_hz2", 1e-2))
    }
    pole_pairs = _int(lt, "pole_pairs", src, 1, 100, "losses") if "pole_pairs" in lt else 0
    if "pole_pairs" in vehicle_motor:
        pp = _int(vehicle_motor, "pole_pairs", vehicle_src, 1, 100, "motor")
        if pole_pairs and pp != pole_pairs:
            raise ConfigError(
                f"{vehicle_src}: motor.pole_pairs = {pp} but {src} has losses.pole_pairs = "
                f"{pole_pairs} (expected the same motor)"
            )
        pole_pairs = pp
    if any(v > 0.0 for v in k.values()) and pole_pairs == 0:
        raise ConfigError(
            f"{src}: missing key losses.pole_pairs (expected an integer >= 1 for the speed-"
            "dependent losses)"
        )
    g = _num(at, "conductance_w_k", src, 0.0, 1e4, "ambient") if "conductance_w_k" in at else 0.0
    if g > 0.0 and "temp_c" not in at:
        raise ConfigError(
            f"{src}: missing key ambient.temp_c (expected the ambient temperature in °C used "
            "when none is measured)"
        )
    t_amb = _num(at, "temp_c", src, -60.0, 100.0, "ambient") if "temp_c" in at else 25.0
    node = _str(at, "node", src, "ambient") if "node" in at else "winding_outer"
    source = lt.get("source", "")
    return LossParameters(
        pole_pairs=pole_pairs,
        k_h_w_per_hz=k["k_h_w_per_hz"],
        k_e_w_per_hz2=k["k_e_w_per_hz2"],
        k_ac_per_hz2=k["k_ac_per_hz2"],
        ambient_conductance_w_k=g,
        ambient_temp_c=t_amb,
        ambient_node=node,
        source=source if isinstance(source, str) else "",
    )
