"""The hot-path shortcuts give the same results as the plain code they replace."""

from __future__ import annotations

import math
import random

import pytest

from controller.battery.params import load_cell_parameters
from controller.can_crc import crc8_sae_j1850, with_crc8_in_byte7
from controller.limits.battery_limits import BatteryHorizonSolver
from controller.limits.combine import ReasonedMinimum
from controller.limits.reasons import Reason
from tests.conftest import REPO

CELLS = ["molicel_p50b", "panasonic_18650pf_2rc", "samsung_inr21700_50e"]


def test_of_two_equals_start_offer_finish() -> None:
    rng = random.Random(3)
    reasons = [Reason.HARDWARE_MOTOR, Reason.MOTOR_THERMAL]
    fused, plain = ReasonedMinimum(2.0), ReasonedMinimum(2.0)
    for _ in range(5000):
        a = rng.choice([rng.uniform(0, 100), math.nan, math.inf, 50.0])
        b = rng.choice([rng.uniform(0, 100), math.nan, 50.0, 51.0])
        if rng.random() < 0.05:
            fused.force(Reason.CONTROLLER_FAULT)
            plain.force(Reason.CONTROLLER_FAULT)
        plain.start(a, reasons[0])
        plain.offer(b, reasons[1])
        expected = plain.finish()
        got = fused.of_two(a, reasons[0], b, reasons[1])
        assert got[1] is expected[1]
        assert got[0] == expected[0] or (math.isnan(got[0]) and math.isnan(expected[0]))


def test_crc_in_byte7_equals_the_generic_crc() -> None:
    rng = random.Random(5)
    for _ in range(2000):
        body = bytes(rng.randrange(256) for _ in range(7))
        frame = with_crc8_in_byte7(int.from_bytes(body + b"\x00", "little"))
        assert frame[:7] == body
        assert frame[7] == crc8_sae_j1850(body)


@pytest.mark.parametrize("cell", CELLS)
def test_merged_grid_slice_equals_the_tables(cell: str) -> None:
    """One bisect on the merged SoC grid reproduces every table at the slice temperature."""
    params = load_cell_parameters(REPO / "config" / "cells" / f"{cell}.json")
    solver = BatteryHorizonSolver(params)
    rng = random.Random(7)
    tables = [params.ocv_v, params.r0_ohm]
    for r, tau in zip(params.r_rc_ohm, params.tau_rc_s, strict=True):
        tables += [r, tau]
    for temp_c in (-15.0, 0.0, 23.4, 45.0):
        sl = solver.slice_at(temp_c)
        key = round(temp_c, 1)
        for _ in range(300):
            soc = rng.uniform(-0.1, 1.1)
            row = sl.row(soc)
            d = soc - row[0]  # the edge rows have zero slopes
            for k, table in enumerate(tables):
                value = row[1 + 2 * k] + row[2 + 2 * k] * d
                assert value == pytest.approx(table(soc, key), rel=1e-9, abs=1e-12)
