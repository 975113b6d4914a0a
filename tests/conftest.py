"""Shared fixtures: repository paths, the ET-17 settings, and the shared data folders."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from cantools.database.can import Database

    from controller.battery.ecm import EcmCell
    from controller.battery.params import CellParameters
    from controller.config.settings import Settings
    from sim_harness.diagnose.battery import CellData

REPO = Path(__file__).resolve().parent.parent
CONFIG_ET17 = REPO / "config" / "et17.toml"

#: the simulator tests' ``settings`` and ``sim`` fixtures
pytest_plugins = ["tests.sim_fixtures"]


@pytest.fixture(autouse=True, scope="session")
def _boot_frame_cache(tmp_path_factory: pytest.TempPathFactory) -> object:
    """`powerctl run` caches its boot frame: in a folder of this test session (child processes
    inherit it), never in the user's cache."""
    from controller.runtime.boot_frame import CACHE_DIR_ENV

    old = os.environ.get(CACHE_DIR_ENV)
    os.environ[CACHE_DIR_ENV] = str(tmp_path_factory.mktemp("boot-frame-cache"))
    yield None
    if old is None:
        os.environ.pop(CACHE_DIR_ENV, None)
    else:
        os.environ[CACHE_DIR_ENV] = old


def shared_dir(name: str) -> Path:
    """``../shared/<name>`` beside the repository (data: overridable by POWERCTL_DATA)."""
    if name == "data" and os.environ.get("POWERCTL_DATA"):
        return Path(os.environ["POWERCTL_DATA"])
    return REPO.parent / "shared" / name


def write_ocv_csv(path: Path) -> Path:
    """The synthetic cell's OCV table as the ``soc, ocv_v`` CSV the diagnose/fit commands read."""
    import csv

    from sim_harness.diagnose.synthetic import ocv_table

    soc, ocv = ocv_table()
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["soc", "ocv_v"])
        for s, v in zip(soc, ocv, strict=True):
            w.writerow([f"{s:.6g}", f"{v:.6g}"])
    return path


def stepped_cell_voltage(params: CellParameters, data: CellData,
                         soc0: float) -> tuple[list[float], EcmCell]:
    """(terminal voltage [V] per sample, the cell) of ``EcmCell`` stepped sample by sample over a
    record (``time_s``, ``current_a``, ``temperature_c``): the per-tick path, to compare with
    ``ecm.simulate``."""
    from controller.battery.ecm import EcmCell

    cell = EcmCell(params, soc0)
    v = [cell.terminal_voltage(float(data.current_a[0]), float(data.temperature_c[0]))]
    for k in range(1, data.n):
        cell.step(float(data.current_a[k]), float(data.temperature_c[k]),
                  float(data.time_s[k] - data.time_s[k - 1]))
        v.append(cell.terminal_voltage(float(data.current_a[k]), float(data.temperature_c[k])))
    return v, cell


@pytest.fixture(scope="session")
def et17_settings() -> Settings:
    from controller.config.loader import load_settings

    return load_settings(CONFIG_ET17)


@pytest.fixture(scope="session")
def et17_db(et17_settings: Settings) -> Database:
    from controller.runtime.dbc import load_settings_dbc

    return load_settings_dbc(et17_settings)


@pytest.fixture
def reference_dir() -> Path:
    p = shared_dir("reference")
    if not p.is_dir():
        pytest.skip(f"reference material not present at {p} (../shared/reference)")
    return p
