"""Load a vehicle configuration file (TOML) into :class:`Settings`, with cross-field checks."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from controller.config.settings import (
    MOTOR_INPUT_STEMS,
    PACK_INPUTS,
    BatterySettings,
    BusSettings,
    DbcSettings,
    EkfSettingsToml,
    EnergySettings,
    InputMapping,
    InverterSettings,
    LimitSettings,
    LoopSettings,
    MessageSettings,
    MotorSettings,
    PlausibilitySettings,
    RecordingSettings,
    Settings,
    TelemetrySettings,
    VehicleSettings,
)
from controller.config.typed import build
from controller.errors import ConfigError
from controller.limits.reasons import Reason

_SECTIONS: dict[str, type] = {
    "vehicle": VehicleSettings,
    "loop": LoopSettings,
    "bus": BusSettings,
    "dbc": DbcSettings,
    "battery": BatterySettings,
    "ekf": EkfSettingsToml,
    "motor": MotorSettings,
    "limits": LimitSettings,
    "plausibility": PlausibilitySettings,
    "energy": EnergySettings,
    "recording": RecordingSettings,
    "telemetry": TelemetrySettings,
}
_REQUIRED = ("vehicle", "dbc", "messages", "inputs", "battery", "motor")


def known_inputs(inverters: tuple[InverterSettings, ...]) -> tuple[str, ...]:
    """All model-input names valid for these inverters."""
    per_motor = tuple(
        f"{stem}_{inv.name.lower()}" for inv in inverters for stem in MOTOR_INPUT_STEMS
    )
    return PACK_INPUTS + per_motor


def parse_settings(data: dict[str, Any], source: str, base_dir: str = ".") -> Settings:
    """Validate a parsed TOML document; ``source`` names the file in error messages."""
    for name in data:
        if name not in _SECTIONS and name not in ("inverters", "messages", "inputs"):
            expected = ", ".join(sorted([*_SECTIONS, "inverters", "messages", "inputs"]))
            raise ConfigError(f"{source}: unknown section '{name}' (expected one of: {expected})")
    for name in _REQUIRED:
        if name not in data:
            raise ConfigError(f"{source}: missing section '{name}'")
    kwargs: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        if name in data:
            if not isinstance(data[name], dict):
                raise ConfigError(f"{source}: '{name}' must be a table")
            kwargs[name] = build(cls, data[name], source, name)
        else:
            kwargs[name] = cls() if name not in _REQUIRED else None
    inverters_raw = data.get("inverters", [])
    if not isinstance(inverters_raw, list) or not all(isinstance(t, dict) for t in inverters_raw):
        raise ConfigError(f"{source}: 'inverters' must be an array of tables ([[inverters]])")
    inverters = tuple(
        build(InverterSettings, t, source, f"inverters[{i}]") for i, t in enumerate(inverters_raw)
    )
    messages = _table_of(data["messages"], MessageSettings, source, "messages")
    inputs = _table_of(data["inputs"], InputMapping, source, "inputs")
    settings = Settings(
        inverters=inverters,
        messages=messages,
        inputs=inputs,
        base_dir=base_dir,
        source=source,
        **kwargs,
    )
    _cross_check(settings)
    return settings


def _table_of(raw: Any, cls: type, source: str, key: str) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: '{key}' must be a table of tables")
    out: dict[str, Any] = {}
    for name, table in raw.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: '{key}.{name}' must be a table, got {table!r}")
        out[name] = build(cls, table, source, f"{key}.{name}")
    return out


def _cross_check(s: Settings) -> None:
    src = s.source
    names = [inv.name for inv in s.inverters]
    if len(set(names)) != len(names):
        raise ConfigError(f"{src}: inverter names must be unique, got {names}")
    valid_inputs = known_inputs(s.inverters)
    for name, mapping in s.inputs.items():
        if name not in valid_inputs:
            raise ConfigError(
                f"{src}: unknown input 'inputs.{name}'"
                f" (expected one of: {', '.join(valid_inputs)})"
            )
        if mapping.message not in s.messages:
            raise ConfigError(
                f"{src}: 'inputs.{name}.message' = '{mapping.message}' has no"
                f" [messages.{mapping.message}] table (timeout and stale reason)"
            )
        if mapping.min >= mapping.max:
            raise ConfigError(f"{src}: 'inputs.{name}': min must be below max")
    for name, msg in s.messages.items():
        if msg.stale_reason not in Reason.__members__:
            expected = ", ".join(r.name for r in Reason if r.name.startswith("STALE_"))
            raise ConfigError(
                f"{src}: 'messages.{name}.stale_reason' = '{msg.stale_reason}' is not a reason code"
                f" (expected one of: {expected})"
            )
        if msg.inverter and msg.inverter not in names:
            raise ConfigError(
                f"{src}: 'messages.{name}.inverter' = '{msg.inverter}' is not an inverter"
                f" (expected one of: {', '.join(names)})"
            )
    for required in ("pack_current_a", "pack_voltage_v"):
        if required not in s.inputs:
            raise ConfigError(f"{src}: missing input mapping 'inputs.{required}'")
    b = s.battery
    if not b.pack_voltage_min_v < b.pack_voltage_nominal_v < b.pack_voltage_max_v:
        raise ConfigError(
            f"{src}: battery voltages must satisfy pack_voltage_min_v < pack_voltage_nominal_v"
            f" < pack_voltage_max_v, got {b.pack_voltage_min_v} / {b.pack_voltage_nominal_v}"
            f" / {b.pack_voltage_max_v}"
        )
    if b.soc_min_fraction >= b.soc_max_fraction:
        raise ConfigError(f"{src}: battery.soc_min_fraction must be below battery.soc_max_fraction")
    if s.motor.units and not s.motor.thermal_params:
        raise ConfigError(f"{src}: motor.units given but no motor.thermal_params file")
    for unit in s.motor.units:
        if unit.inverter not in names:
            raise ConfigError(
                f"{src}: motor unit '{unit.name}' names inverter '{unit.inverter}', which is not"
                f" in [[inverters]] ({', '.join(names)})"
            )
    lim = s.limits
    if lim.published_horizon_s not in lim.horizons_s:
        raise ConfigError(
            f"{src}: limits.published_horizon_s = {lim.published_horizon_s} must be one of"
            f" limits.horizons_s {list(lim.horizons_s)}"
        )
    temps = [p.temp_c for p in lim.derating]
    if temps != sorted(temps) or len(set(temps)) != len(temps):
        raise ConfigError(f"{src}: limits.derating temperatures must be strictly ascending")


def read_toml(path: str | Path, what: str = "config file") -> tuple[dict[str, Any], bytes]:
    """(parsed TOML, raw bytes) of ``path``; one-line ConfigError naming ``what`` it should be."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: {what} not found") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read {what} ({exc.strerror})") from None
    try:
        return tomllib.loads(raw.decode("utf-8")), raw
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: {what} is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc}); expected a {what}") from None


def load_settings(path: str | Path) -> Settings:
    """Read and validate a vehicle config file; raises :class:`ConfigError` with one line."""
    p = Path(path)
    data, _ = read_toml(p)
    settings = parse_settings(data, str(p), str(p.parent))
    check_referenced_files(settings)
    return settings


def check_referenced_files(settings: Settings) -> None:
    """Every file the config names (DBC, cell and motor parameter files) exists; the error says
    that paths in a config file are relative to that file's folder."""
    named = [("dbc.files", f) for f in settings.dbc.files]
    named.append(("battery.cell_params", settings.battery.cell_params))
    if settings.motor.thermal_params:
        named.append(("motor.thermal_params", settings.motor.thermal_params))
    for key, relative in named:
        if relative and not settings.resolve(relative).is_file():
            folder = Path(settings.base_dir).resolve()
            raise ConfigError(
                f"{settings.source}: {key} {relative!r} not found (paths in a config file are"
                f" relative to its folder, {folder}: copy what it names along, or give absolute"
                " paths)")
