"""EKF noise settings for validation: documented defaults, a TOML/JSON file, CLI overrides.

The file may be the runtime config itself (its ``[ekf]`` table is used) or a small file with the
same keys at the top level or under ``ekf``; either way the keys are checked by the runtime
config's own ``[ekf]`` schema (types, ranges, unknown keys).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from controller.battery.ekf import SLOW_BRANCH_TAU_S, EkfSettings
from controller.cli_contract import read_text
from controller.config.settings import EkfSettingsToml
from controller.config.typed import build
from controller.errors import ConfigError

#: Defaults: SoC random walk 1e-6 /√s (coulomb counting with a well-known current sensor), RC
#: random walk 1e-4 V/√s, voltage σ 20 mV (the model's error level at 25 °C, not the sensor's
#: noise: the filter should not trust every sample), initial SoC σ 0.2 (a 20-point error is
#: plausible), initial RC σ 20 mV.
DEFAULT_EKF = {
    "soc_process_noise": 1e-6,
    "rc_process_noise_v": 1e-4,
    "voltage_noise_v": 0.02,
    "initial_soc_sigma": 0.2,
    "initial_rc_sigma_v": 0.02,
    "slow_branch_tau_s": SLOW_BRANCH_TAU_S,
    "model_error_noise_scale": 0.0,
    "model_error_bias_tau_s": 0.0,
    "initial_slow_sigma_v": 0.0,
    "measurement_interval_s": 0.0,
}
KEYS = tuple(DEFAULT_EKF)


def load_ekf_file(path: str | Path) -> dict[str, float]:
    """The EKF keys from a TOML or JSON file (``[ekf]`` table or top level)."""
    p = Path(path)
    text = read_text(p, "EKF settings file", ConfigError)
    try:
        data: Any = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{p}: not valid {p.suffix.lstrip('.') or 'TOML'} ({exc})") from None
    prefix = ""
    if isinstance(data, dict) and isinstance(data.get("ekf"), dict):
        data, prefix = data["ekf"], "ekf"
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a table of EKF settings")
    if data and not set(data) & set(KEYS):
        raise ConfigError(f"{p}: no EKF keys found (expected {', '.join(KEYS)})")
    checked = build(EkfSettingsToml, data, str(p), prefix)
    return {key: float(getattr(checked, key)) for key in KEYS if key in data}


def make_settings(file: str | None, overrides: dict[str, float | None]) -> EkfSettings:
    """Defaults ← file ← CLI overrides; ConfigError on an invalid value."""
    values = dict(DEFAULT_EKF)
    if file is not None:
        values.update(load_ekf_file(file))
    given = {k: v for k, v in overrides.items() if v is not None}
    for key, value in given.items():  # the runtime config's bounds, the option named
        try:
            build(EkfSettingsToml, {key: value}, "", "")
        except ConfigError as exc:
            why = str(exc).split(f"key '{key}' ", 1)[-1]
            raise ConfigError(f"--{key.replace('_', '-')} {why}") from None
    values.update(given)
    try:
        return EkfSettings(**values)
    except ValueError as exc:
        raise ConfigError(f"EKF settings: {exc}") from None
