"""Fixtures of the simulator tests: the ET-17 vehicle settings and its endurance sim settings.

Registered in ``conftest.py`` as a pytest plugin (``pytest_plugins``), used by the
``test_sim_*`` modules.
"""

from __future__ import annotations

import pytest

from controller.config.settings import Settings
from sim_harness.sim.config import SimSettings, load_sim_settings
from tests.conftest import REPO

SIM_CONFIG = REPO / "config" / "sim" / "et17_endurance.toml"


@pytest.fixture(scope="module")
def settings(et17_settings: Settings) -> Settings:
    """The ET-17 settings (conftest's session fixture, under the name these tests use)."""
    return et17_settings


@pytest.fixture(scope="module")
def sim() -> SimSettings:
    return load_sim_settings(SIM_CONFIG)
