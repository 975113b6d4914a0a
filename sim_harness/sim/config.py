"""Settings of the plant simulator (``config/sim/*.toml``), strictly typed, SI units in the names.

Every physical value lives in the TOML file with its source or the reasoning behind the estimate;
the dataclasses here only declare names, types and valid ranges.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.config.typed import bounds, build
from controller.errors import ConfigError

_POS = bounds(0.0, 1e9, min_exclusive=True)
_NONNEG = bounds(0.0, 1e9)


@dataclass(frozen=True)
class VehicleSim:
    """Truth vehicle: mass, road load (Falai et al. 2022, eq. 16/18), wheel, gearing.

    With ``parameters_file`` (relative to the sim config) the chassis values come from that
    vehicle file (``config/vehicles/et17_vehicle.toml`` format) and must not be repeated here.
    """

    max_brake_decel_mps2: float = field(metadata=_POS)
    parameters_file: str = ""
    mass_kg: float = field(default=math.nan, metadata=_POS)
    rotating_mass_kg: float = field(default=math.nan, metadata=_NONNEG)
    road_load_a_n: float = field(default=math.nan, metadata=_NONNEG)
    road_load_b_n_per_mps: float = field(default=0.0, metadata=_NONNEG)
    road_load_c_n_per_mps2: float = field(default=math.nan, metadata=_NONNEG)
    wheel_radius_m: float = field(default=math.nan, metadata=_POS)
    gear_ratio: float = field(default=math.nan, metadata=_POS)
    gear_efficiency: float = field(default=math.nan,
                                   metadata=bounds(0.0, 1.0, min_exclusive=True))
    #: Tyre cornering drag F = k · m v² |κ| (k ≈ slip angle in rad; 0 = eq. 18 only).
    cornering_drag_coeff: float = field(default=0.0, metadata=bounds(0.0, 0.5))


#: Vehicle-file keys (section, key) of the chassis values VehicleSim can take from it.
VEHICLE_FILE_KEYS: dict[str, tuple[str, str]] = {
    "mass_kg": ("mass", "mass_with_driver_kg"),
    "rotating_mass_kg": ("mass", "rotating_mass_kg"),
    "road_load_a_n": ("tyres", "road_load_a_n"),
    "road_load_c_n_per_mps2": ("aero", "road_load_c_n_per_mps2"),
    "wheel_radius_m": ("tyres", "wheel_radius_m"),
    "gear_ratio": ("driveline", "gear_ratio"),
    "gear_efficiency": ("driveline", "gear_efficiency"),
}


def _with_vehicle_file(table: dict[str, Any], base: Path, source: str) -> dict[str, Any]:
    """Fill the chassis keys of the [vehicle] table from its ``parameters_file``."""
    name = table.get("parameters_file", "")
    if not name:
        return table
    if not isinstance(name, str):
        raise ConfigError(f"{source}: key 'vehicle.parameters_file' must be a string")
    path = base / name
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{source}: vehicle.parameters_file {path} not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{source}: vehicle.parameters_file {path}: unreadable ({exc})"
                          ) from None
    out = dict(table)
    for key, (section, vkey) in VEHICLE_FILE_KEYS.items():
        if key in table:
            raise ConfigError(f"{source}: key 'vehicle.{key}' is also in {path}"
                              f" ([{section}] {vkey}); give it in one place only")
        value = data.get(section, {}).get(vkey) if isinstance(data.get(section), dict) else None
        if value is None:
            raise ConfigError(f"{path}: missing key '{section}.{vkey}' (needed by the simulator)")
        out[key] = value
    return out


@dataclass(frozen=True)
class PowertrainSim:
    """One EMRAX 188 HV + DTI HV-500 per rear wheel (both identical)."""

    torque_constant_nm_per_a_rms: float = field(metadata=_POS)
    max_torque_nm: float = field(metadata=_POS)
    max_power_kw: float = field(metadata=_POS)
    max_speed_rpm: float = field(metadata=_POS)
    phase_resistance_ohm: float = field(metadata=_POS)
    resistance_alpha_per_k: float = field(metadata=_NONNEG)
    iron_loss_w_per_krpm2: float = field(metadata=_NONNEG)
    inverter_efficiency: float = field(metadata=bounds(0.0, 1.0, min_exclusive=True))
    regen_min_speed_mps: float = field(metadata=_NONNEG)
    inverter_temp_rise_k: float = field(metadata=_NONNEG)


@dataclass(frozen=True)
class BatterySim:
    """Truth pack: systematic offsets versus the controller's cell table and cell-to-cell spread."""

    initial_soc_fraction: float = field(metadata=bounds(0.0, 1.0))
    capacity_scale: float = field(metadata=_POS)
    r0_scale: float = field(metadata=_POS)
    rc_scale: float = field(metadata=_POS)
    ocv_offset_v: float = field(metadata=bounds(-0.5, 0.5))
    capacity_spread_sigma: float = field(metadata=bounds(0.0, 0.3))
    resistance_spread_sigma: float = field(metadata=bounds(0.0, 0.5))
    soc_spread_sigma: float = field(metadata=bounds(0.0, 0.2))
    cell_heat_capacity_j_per_k: float = field(metadata=_POS)
    cell_cooling_w_per_k: float = field(metadata=_NONNEG)
    cooling_spread_sigma: float = field(metadata=bounds(0.0, 1.0))
    initial_temp_c: float = field(metadata=bounds(-40.0, 80.0))


@dataclass(frozen=True)
class BmsSim:
    """The truth BMS's own limits (Orion-like DCL/CCL derating) and its SoC offset."""

    dcl_max_a: float = field(metadata=_POS)
    ccl_max_a: float = field(metadata=_NONNEG)
    dcl_zero_cell_v: float = field(metadata=_POS)
    dcl_full_cell_v: float = field(metadata=_POS)
    temp_derate_start_c: float
    temp_derate_zero_c: float
    soc_offset_pct: float = field(metadata=bounds(-20.0, 20.0))


@dataclass(frozen=True)
class MotorThermalSim:
    """Truth motor network: the controller's parameter file with other calibration multipliers."""

    convection_scale: float = field(metadata=_POS)
    contact_scale: float = field(metadata=_POS)
    capacitance_scale: float = field(metadata=_POS)
    initial_temp_c: float = field(metadata=bounds(-40.0, 150.0))


@dataclass(frozen=True)
class CoolantSim:
    """First-order coolant loop: C dT/dt = losses − (UA0 + UA_v·v)(T − T_ambient)."""

    heat_capacity_j_per_k: float = field(metadata=_POS)
    radiator_ua_w_per_k: float = field(metadata=_NONNEG)
    radiator_ua_per_mps_w_per_k: float = field(metadata=_NONNEG)
    initial_temp_c: float = field(metadata=bounds(-40.0, 120.0))
    ambient_temp_c: float = field(metadata=bounds(-40.0, 60.0))


@dataclass(frozen=True)
class TrackSegment:
    """A straight (radius 0) or an arc (radius > 0, turn angle in degrees) with a constant grade."""

    length_m: float = field(default=0.0, metadata=_NONNEG)
    radius_m: float = field(default=0.0, metadata=_NONNEG)
    angle_deg: float = field(default=0.0, metadata=bounds(-720.0, 720.0))
    grade_pct: float = field(default=0.0, metadata=bounds(-30.0, 30.0))


@dataclass(frozen=True)
class TrackSim:
    """Track curvature profile and the acceleration limits that turn it into a speed profile."""

    segments: tuple[TrackSegment, ...]
    lateral_accel_mps2: float = field(metadata=_POS)
    accel_mps2: float = field(metadata=_POS)
    brake_mps2: float = field(metadata=_POS)
    top_speed_mps: float = field(metadata=_POS)
    grid_step_m: float = field(default=1.0, metadata=bounds(0.05, 10.0))


@dataclass(frozen=True)
class DriverSim:
    """Driver: follows the (paced) speed profile by torque demand."""

    preview_s: float = field(metadata=_NONNEG)
    speed_gain_per_s: float = field(metadata=_POS)
    pace: float = field(metadata=bounds(0.1, 1.0))
    check_lap_pace: float = field(metadata=bounds(0.1, 1.0))
    power_cap_kw: float = field(metadata=_POS)
    regen_torque_max_nm: float = field(metadata=_NONNEG)
    #: Lap-to-lap pace variation of the driver, 1 σ (fraction of the pace; seeded).
    pace_lap_sigma: float = field(default=0.0, metadata=bounds(0.0, 0.2))


@dataclass(frozen=True)
class ScenarioSim:
    """FSAE endurance (Quilici et al. 2026): a system-check lap, N laps, driver change, N laps."""

    check_laps: int = field(metadata=bounds(0, 10))
    laps_per_stint: int = field(metadata=bounds(1, 100))
    stints: int = field(metadata=bounds(1, 10))
    driver_change_s: float = field(metadata=_NONNEG)
    start_hold_s: float = field(metadata=_NONNEG)
    max_duration_s: float = field(metadata=_POS)


@dataclass(frozen=True)
class SensorSim:
    """Frame rates, noise (1 σ) and offsets of what the BMS, inverters and sensor node report."""

    bms_pack_hz: float = field(metadata=_POS)
    bms_slow_hz: float = field(metadata=_POS)
    inverter_fast_hz: float = field(metadata=_POS)
    inverter_temps_hz: float = field(metadata=_POS)
    vehicle_sensors_hz: float = field(metadata=_POS)
    pack_current_noise_a: float = field(metadata=_NONNEG)
    pack_current_offset_a: float
    pack_voltage_noise_v: float = field(metadata=_NONNEG)
    pack_voltage_offset_v: float
    cell_voltage_noise_v: float = field(metadata=_NONNEG)
    temp_noise_c: float = field(metadata=_NONNEG)
    motor_temp_offset_c: float
    coolant_offset_rl_c: float
    coolant_offset_rr_c: float
    phase_current_noise_a: float = field(metadata=_NONNEG)
    dc_current_noise_a: float = field(metadata=_NONNEG)
    speed_noise_mps: float = field(metadata=_NONNEG)


@dataclass(frozen=True)
class OutputSim:
    """What the run writes."""

    csv_every_n_ticks: int = field(default=10, metadata=bounds(1, 100_000))
    plots: bool = True
    can_log: bool = True


@dataclass(frozen=True)
class SimSettings:
    """One simulator configuration file."""

    seed: int
    vehicle: VehicleSim
    powertrain: PowertrainSim
    battery: BatterySim
    bms: BmsSim
    motor_thermal: MotorThermalSim
    coolant: CoolantSim
    track: TrackSim
    driver: DriverSim
    scenario: ScenarioSim
    sensors: SensorSim
    output: OutputSim = field(default_factory=OutputSim)
    #: Free-text provenance of the values (by section); not used by the model.
    provenance: dict[str, str] = field(default_factory=dict)
    source: str = ""


def load_sim_settings(path: str | Path) -> SimSettings:
    """Read and validate a simulator config file (ConfigError with one line on bad content)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: simulator config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read simulator config ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: simulator config is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML ({exc})") from None
    if "source" in data:
        raise ConfigError(f"{p}: unknown key 'source'")
    data["source"] = str(p)
    if isinstance(data.get("vehicle"), dict):
        data["vehicle"] = _with_vehicle_file(data["vehicle"], p.parent, str(p))
    s = build(SimSettings, data, str(p))
    missing = [k for k in VEHICLE_FILE_KEYS if not math.isfinite(getattr(s.vehicle, k))]
    if missing:
        raise ConfigError(f"{p}: missing key 'vehicle.{missing[0]}' (or set"
                          " vehicle.parameters_file)")
    if not s.track.segments:
        raise ConfigError(f"{p}: track.segments is empty (expected at least one segment)")
    for i, seg in enumerate(s.track.segments):
        if seg.radius_m > 0.0 and seg.angle_deg == 0.0:
            raise ConfigError(f"{p}: track.segments[{i}] has radius_m but angle_deg = 0")
        if seg.radius_m == 0.0 and seg.length_m <= 0.0:
            raise ConfigError(f"{p}: track.segments[{i}] is a straight with length_m <= 0")
    if s.bms.dcl_full_cell_v <= s.bms.dcl_zero_cell_v:
        raise ConfigError(f"{p}: bms.dcl_full_cell_v must be > bms.dcl_zero_cell_v")
    if s.bms.temp_derate_zero_c <= s.bms.temp_derate_start_c:
        raise ConfigError(f"{p}: bms.temp_derate_zero_c must be > bms.temp_derate_start_c")
    return s
