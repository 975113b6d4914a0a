"""Start-up: the cached boot frame and what the start path imports before it goes out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from controller.cli import main
from controller.config.loader import load_settings
from controller.runtime.boot_frame import (
    CACHE_DIR_ENV,
    LIMIT_SIGNALS,
    cache_dir,
    read_boot_frame,
    write_boot_frame,
)
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from tests.can_helpers import decode_signals
from tests.cli_fixtures import CONFIG_ET17, REPO

#: Modules that the start path must not import before the boot frame is sent (they come with
#: the controller's models afterwards).
HEAVY_BEFORE_BOOT = ("controller.runtime.controller", "controller.battery", "controller.thermal",
                     "controller.can_codec", "controller.limits.calculator", "cantools", "scipy",
                     "matplotlib", "sim_harness")


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_boot_frame_is_the_first_frame_with_counter_zero(cache: Path) -> None:
    settings = load_settings(CONFIG_ET17)
    assert read_boot_frame(settings) is None  # nothing cached yet
    assert write_boot_frame(settings) is not None and cache_dir() == cache
    boot = read_boot_frame(settings)
    assert boot is not None
    db = load_settings_dbc(settings)
    message = db.get_message_by_name("PowerLimits")
    first = next(f for f in Controller(settings, db).step(0.0)
                 if f.arbitration_id == message.frame_id)
    b = decode_signals(message, boot.data, decode_choices=False)
    f = decode_signals(message, first.data, decode_choices=False)
    assert boot.arbitration_id == message.frame_id
    assert b["Counter"] == 0 and f["Counter"] == 1  # the controller's frames follow on
    assert all(b[name] == 0 for name in LIMIT_SIGNALS)
    assert b["Status"] == f["Status"] == 2 and b["ActiveConstraint"] == f["ActiveConstraint"]


def test_stale_or_unsafe_cache_entry_is_not_sent(cache: Path, tmp_path: Path) -> None:
    settings = load_settings(CONFIG_ET17)
    path = write_boot_frame(settings)
    assert path is not None
    entry = json.loads(path.read_text())
    # a limit above 0 with a correct checksum: refused all the same
    from controller.can_crc import with_crc8_in_byte7

    data = bytearray.fromhex(entry["data"])
    payload = int.from_bytes(bytes(data[:7]), "little") | (1 << entry["limit_fields"][0][0])
    entry["data"] = with_crc8_in_byte7(payload).hex()
    path.write_text(json.dumps(entry))
    assert read_boot_frame(settings) is None
    path.write_text("{not json")
    assert read_boot_frame(settings) is None
    # an edited config has another key: the old entry is not used
    write_boot_frame(settings)
    edited = tmp_path / "et17_copy.toml"
    edited.write_text(CONFIG_ET17.read_text() + "\n# edited\n")
    copy = load_settings(CONFIG_ET17)
    object.__setattr__(copy, "source", str(edited))
    assert read_boot_frame(copy) is None and read_boot_frame(settings) is not None


def test_run_sends_the_boot_frame_first_from_the_second_start(cache: Path,
                                                              tmp_path: Path) -> None:
    db = load_settings_dbc(load_settings(CONFIG_ET17))
    message = db.get_message_by_name("PowerLimits")
    counters = []
    for k in range(2):
        rec = tmp_path / f"run{k}.log"
        assert main(["run", "--config", str(CONFIG_ET17), "--interface", "virtual",
                     "--channel", f"boot-{k}", "--max-ticks", "2", "--record", str(rec)]) == 0
        sent = [m for m in can.LogReader(str(rec)) if m.arbitration_id == message.frame_id]
        counters.append([decode_signals(message, m.data)["Counter"] for m in sent[:3]])
    assert counters[0][:2] == [1, 2]  # first start: no boot frame, it caches one
    assert counters[1][:3] == [0, 1, 2]  # then the boot frame leads


def test_start_path_imports_no_models_before_the_boot_frame() -> None:
    """Loose regression bound: `import controller.service` (all that runs before the boot frame
    besides reading the config and opening the bus) loads none of the models, cantools or
    offline tools, and few of the controller's modules."""
    code = ("import json, sys; import controller.service;"
            " print(json.dumps(sorted(sys.modules)))")
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    modules = json.loads(res.stdout.strip().splitlines()[-1])
    heavy = [m for m in modules if m.startswith(HEAVY_BEFORE_BOOT)]
    assert not heavy, heavy
    own = [m for m in modules if m.startswith("controller")]
    assert len(own) <= 30, own
