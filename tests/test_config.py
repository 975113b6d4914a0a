"""Config loading: typed, validated settings; one-line errors naming file, key and expectation."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from controller.config.loader import load_settings, parse_settings
from controller.config.settings import Settings
from controller.errors import ConfigError
from tests.conftest import CONFIG_ET17, REPO


def _et17_data() -> dict[str, Any]:
    return tomllib.loads(CONFIG_ET17.read_text())


def test_et17_loads_with_seed_table_1_values(et17_settings: Settings) -> None:
    b = et17_settings.battery
    assert (b.n_series, b.n_parallel) == (144, 3)
    assert (b.pack_voltage_min_v, b.pack_voltage_nominal_v, b.pack_voltage_max_v) == (
        360.0,
        532.8,
        600.0,
    )
    assert b.capacity_ah == 15.0 and b.energy_kwh == 8.0
    assert et17_settings.motor.max_current_a == 200.0
    assert [u.name for u in et17_settings.motor.units] == ["RL", "RR"]
    assert et17_settings.loop.period_s == 0.01


def test_two_wheeler_loads() -> None:
    s = load_settings(REPO / "config" / "two_wheeler.toml")
    assert (s.battery.n_series, s.battery.n_parallel) == (20, 9)
    assert s.battery.capacity_ah == pytest.approx(44.1)


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda d: d["battery"].update(bogus=1), "unknown key 'battery.bogus'"),
        (lambda d: d["battery"].pop("n_series"), "missing key 'battery.n_series'"),
        (lambda d: d["battery"].update(n_series="144"), "'battery.n_series' must be an integer"),
        (lambda d: d["loop"].update(period_s=5.0), "'loop.period_s' must be <= 1.0"),
        (lambda d: d["loop"].update(period_s=0.0), "'loop.period_s' must be >= 0.001"),
        (
            lambda d: d["inputs"]["pack_current_a"].update(message="Nope"),
            "'inputs.pack_current_a.message' = 'Nope'",
        ),
        (
            lambda d: d["inputs"].update(warp_drive_a={"message": "BMS_PackState", "signal": "x"}),
            "unknown input 'inputs.warp_drive_a'",
        ),
        (
            lambda d: d["messages"]["BMS_Limits"].update(stale_reason="SOMETHING"),
            "is not a reason code",
        ),
        (lambda d: d["limits"].update(published_horizon_s=7.0), "published_horizon_s"),
        (lambda d: d.update(extra={}), "unknown section 'extra'"),
        (lambda d: d["battery"].update(pack_voltage_min_v=700.0), "pack_voltage_min_v <"),
    ],
)
def test_bad_config_gives_one_line_naming_the_key(
    mutate: Callable[[dict[str, Any]], object], expected: str
) -> None:
    data = _et17_data()
    mutate(data)
    with pytest.raises(ConfigError) as info:
        parse_settings(data, "et17.toml", str(CONFIG_ET17.parent))
    message = str(info.value)
    assert expected in message
    assert message.startswith("et17.toml")
    assert "\n" not in message


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[battery\nn = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_settings(bad)
    with pytest.raises(ConfigError, match="config file not found"):
        load_settings(tmp_path / "missing.toml")


def _powerctl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "controller.cli", *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )


def test_check_config_cli_ok_and_bad_exit_2(tmp_path: Path) -> None:
    ok = _powerctl("check-config", str(CONFIG_ET17))
    assert ok.returncode == 0, ok.stderr
    assert "OK" in ok.stdout
    data = CONFIG_ET17.read_text().replace("n_series = 144", "n_series = -3")
    bad = tmp_path / "et17.toml"
    bad.write_text(data)
    res = _powerctl("check-config", str(bad))
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert "battery.n_series" in lines[0] and "Traceback" not in res.stderr


@pytest.mark.parametrize(("setting", "cell", "expected"), [
    ("model_error_noise_scale = 2.0", "panasonic_18650pf_2rc.json",
     "ekf.model_error_noise_scale = 2 needs a cell file with a voltage_margin"),
    ("model_error_bias_tau_s = 100.0", "panasonic_18650pf_2rc.json",
     "ekf.model_error_bias_tau_s = 100 needs a cell file with a voltage_margin"),
    ("initial_slow_sigma_v = 0.01", "molicel_p50b.json",
     "ekf initial_slow_sigma_v > 0 has no branch to act on"),
])
def test_check_config_refuses_an_ekf_setting_the_cell_cannot_serve_with_the_file_prefix(
        tmp_path: Path, setting: str, cell: str, expected: str) -> None:
    """The estimator's refusals (checked when check-config builds the controller) carry the
    ``FILE:`` prefix of the other check-config errors: one line, exit 2."""
    text = CONFIG_ET17.read_text(encoding="utf-8").replace(
        "\n[ekf]", f"\n[ekf]\n{setting}", 1).replace("cells/molicel_p50b.json", f"cells/{cell}")
    for rel, absolute in (('"../dbc/', f'"{REPO}/dbc/'), ('"cells/', f'"{REPO}/config/cells/'),
                          ('"motors/', f'"{REPO}/config/motors/')):
        text = text.replace(rel, absolute)
    config = tmp_path / "et17.toml"
    config.write_text(text, encoding="utf-8")
    res = _powerctl("check-config", str(config))
    assert res.returncode == 2, res.stdout
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert lines[0].startswith(f"powerctl: error: {config}: "), lines[0]
    assert expected in lines[0]


def test_missing_log_file_exit_2(tmp_path: Path) -> None:
    res = _powerctl(
        "replay",
        str(tmp_path / "nope.log"),
        "--config",
        str(CONFIG_ET17),
        "--out",
        str(tmp_path / "o.log"),
    )
    assert res.returncode == 2
    assert "file not found" in res.stderr and "Traceback" not in res.stderr


def test_help_is_complete() -> None:
    res = _powerctl("--help")
    assert res.returncode == 0
    for word in ("run", "replay", "check-config"):
        assert word in res.stdout
    for sub in (("run",), ("replay",), ("check-config",)):
        r = _powerctl(*sub, "--help")
        assert r.returncode == 0 and "usage:" in r.stdout, r.stderr
