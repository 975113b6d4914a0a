"""The hot-path shortcuts give the same results as the plain code they replace."""

from __future__ import annotations

import math
import random

import can
import pytest
from cantools.database.can import Database

from controller.battery.params import load_cell_parameters
from controller.can_crc import crc8_sae_j1850, with_crc8_in_byte7
from controller.config.settings import Settings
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


@pytest.mark.parametrize("cell", ["molicel_p50b", "panasonic_18650pf_2rc"])
def test_warm_started_solver_agrees_with_a_cold_one(cell: str) -> None:
    """The solver's warm start (previous root, binding flag) returns what a fresh solver returns
    on the same inputs, within the root tolerance, and never more than the bound allows."""
    params = load_cell_parameters(REPO / "config" / "cells" / f"{cell}.json")
    warm = BatteryHorizonSolver(params)
    cold = BatteryHorizonSolver(params)  # its warm-start memory is cleared before each solve

    def forget(solver: BatteryHorizonSolver) -> None:
        solver._last_root.clear()
        solver._binding.clear()

    rng = random.Random(11)
    soc, temp_c, cap = 0.3, 25.0, 60.0
    v_rc = [0.0] * params.n_rc
    for _ in range(2000):
        soc = min(1.0, max(0.0, soc + rng.gauss(0.0, 0.002)))
        if rng.random() < 0.01:
            temp_c = rng.uniform(-10.0, 45.0)
        for k in range(params.n_rc):
            v_rc[k] = max(-0.2, min(0.2, v_rc[k] + rng.gauss(0.0, 0.003)))
        if rng.random() < 0.05:
            cap = rng.uniform(0.0, 80.0)
        for discharge in (True, False):
            bound = params.voltage_min_v if discharge else params.voltage_max_v
            a, _ = warm.solve(soc, temp_c, v_rc, 10.0, bound, discharge, cap)
            forget(cold)
            b, _ = cold.solve(soc, temp_c, v_rc, 10.0, bound, discharge, cap)
            assert 0.0 <= a <= cap
            assert a == pytest.approx(b, abs=0.05)  # A per cell: both within the tolerance
            if 0.0 < a < cap:  # binding: the bound holds at the warm result (a cold check)
                forget(cold)
                c, _ = cold.solve(soc, temp_c, v_rc, 10.0, bound, discharge, a)
                assert c == a


def _dti_ids(frames: list[can.Message]) -> list[int]:
    return sorted(f.arbitration_id for f in frames[2:])


def test_dti_commands_go_out_on_change_and_on_refresh(
    et17_settings: Settings, et17_db: Database
) -> None:
    """Unchanged commands are sent every command_refresh_s (counted in ticks); a change (a
    decrease) goes out at once; force_commands sends all of them on the next tick."""
    from controller.runtime.outputs import OutputFrames

    out = OutputFrames(et17_settings, et17_db)
    refresh = round(et17_settings.inverters[0].command_refresh_s / et17_settings.loop.period_s)
    n_cmd = 4 * len(out.inverter_units)

    def tick(k: int, dc_a: float = 100.0) -> list[int]:
        frames = out.encode_limits(0.01 * k, 200.0, 50.0, 80.0, 20.0, 0, 0, [150.0, 150.0],
                                   [0, 0], [dc_a, dc_a], [25.0, 25.0], [300.0, 300.0])
        return _dti_ids(frames)

    sent = [len(tick(k)) for k in range(3 * refresh + 1)]
    assert sent[0] == n_cmd  # the first tick sends every command
    assert [k for k, n in enumerate(sent) if n] == [0, refresh, 2 * refresh, 3 * refresh]
    assert all(n == n_cmd for n in sent if n)
    k = 3 * refresh + 1
    assert len(tick(k, dc_a=90.0)) == len(out.inverter_units)  # the DC limits only, at once
    assert tick(k + 1, dc_a=90.0) == []
    out.force_commands()
    assert len(tick(k + 2, dc_a=90.0)) == n_cmd
