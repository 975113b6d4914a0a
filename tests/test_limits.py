"""Predictive limits: properties, holding the published limit, reason codes, safe values."""

from __future__ import annotations

import dataclasses
import math
import random
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from controller.battery.ecm import EcmCell
from controller.battery.params import CellParameters, load_cell_parameters
from controller.config.settings import Settings
from controller.limits.battery_limits import (
    _BRACKET_A,
    _TOLERANCE_V,
    BatteryHorizonSolver,
    margin_v,
)
from controller.limits.calculator import (
    LimitOutput,
    MotorInputs,
    PackInputs,
    PredictiveLimitCalculator,
)
from controller.limits.reasons import Reason, Status
from tests.can_helpers import decode_signals, load_dbc
from tests.conftest import REPO


class FixedMotor:
    """A thermal source that answers a fixed current."""

    def __init__(self, current_a: float) -> None:
        self.current_a = current_a

    def max_constant_current_a(self, horizon_s: float, t_max_c: float) -> float:
        return self.current_a


@pytest.fixture(scope="module")
def cell() -> CellParameters:
    return load_cell_parameters(REPO / "config" / "cells" / "molicel_p50b.json")


def _pack(soc: float = 0.6, temp_c: float = 25.0, v_rc: float = 0.0, **kw: float) -> PackInputs:
    p = PackInputs(
        fault=Reason.NONE,
        soc=soc,
        soc_sigma=0.01,
        v_rc_v=[v_rc],
        model_temp_c=temp_c,
        cell_temp_max_c=temp_c,
        cell_temp_min_c=temp_c,
    )
    for k, v in kw.items():
        setattr(p, k, v)
    return p


def _compute(
    settings_: Settings,
    cell: CellParameters,
    pack: PackInputs,
    motors: list[float] | None = None,
    calc: PredictiveLimitCalculator | None = None,
) -> LimitOutput:
    calc = calc or PredictiveLimitCalculator(settings_, cell)
    m = [MotorInputs(source=FixedMotor(a), fault=Reason.NONE) for a in (motors or [500.0, 500.0])]
    # dt large: the slew limiter lets the first call reach its target (fresh calculator).
    return calc.compute(pack, m, 1e6, True)


def test_hold_published_10s_discharge_limit_ends_within_1pct_above_vmin(
    et17_settings: Settings, cell: CellParameters
) -> None:
    """Holding the limit from the SoC estimate ends with V − k·σ_V within 1 % above V_min
    (σ_V from the OCV slope at the end SoC and the cell file's model-error term at the limit's
    current)."""
    k = et17_settings.limits.soc_sigma_k
    for soc, temp in ((0.15, 25.0), (0.2, 0.0), (0.2, -10.0), (0.15, 10.0), (0.3, 10.0)):
        pack = _pack(soc=soc, temp_c=temp, v_rc=0.02)
        out = _compute(et17_settings, cell, pack)
        assert out.discharge_reason is Reason.VOLTAGE_MIN, (soc, temp, out.discharge_reason)
        i_cell = out.discharge_current_a / et17_settings.battery.n_parallel
        sim = EcmCell(cell, soc, [0.02])
        for _ in range(1000):
            sim.step(i_cell, temp, 0.01)
        v_end = sim.terminal_voltage(i_cell, temp)
        slope = cell.ocv_v.d_dsoc(sim.soc, round(temp, 1))
        term = cell.voltage_margin  # σ_model = a + b·|i| at the limit's own cell current
        model = 0.0 if term is None else term.sigma_v(soc, temp, 10.0, i_cell)
        margin = k * math.hypot(slope * pack.soc_sigma, model)
        v_min = et17_settings.battery.pack_voltage_min_v / et17_settings.battery.n_series
        assert margin > 0.0
        assert v_min - 1e-3 <= v_end - margin <= 1.01 * v_min, (soc, temp, v_end, margin)
        # Power = current × predicted voltage at that current at the horizon's end − margin.
        assert out.discharge_power_kw == pytest.approx(
            out.discharge_current_a * (v_end - margin) * et17_settings.battery.n_series / 1000,
            rel=0.01,
        )


def _bound_excess_v(solver: BatteryHorizonSolver, soc: float, temp_c: float, v_rc: list[float],
                    horizon_s: float, bound_v: float, discharge: bool, current_a: float,
                    k: float, soc_sigma: float, surface_drop: float) -> float:
    """How far the voltage bound holds [V, cell] at a cell current magnitude, from the solver's
    public prediction and margin (both points): V − k·σ_V − V_min (discharge), V_max − V − k·σ_V
    (charge); ≥ 0 where the bound holds."""
    sign = 1.0 if discharge else -1.0
    v0, v1, s0, s1 = solver.prediction(soc, temp_c, v_rc, sign * current_a, horizon_s,
                                       sign * k * soc_sigma, surface_drop)
    sm = solver.model_sigma_v(soc, temp_c, horizon_s, current_a) if k > 0.0 else 0.0
    m0, m1 = margin_v(s0, k, sm), margin_v(s1, k, sm)
    if discharge:
        return min(v0 - m0, v1 - m1) - bound_v
    return bound_v - max(v0 + m0, v1 + m1)


SHIPPED_CELLS = sorted((REPO / "config" / "cells").glob("*.json"))


@pytest.mark.parametrize("cell_file", SHIPPED_CELLS, ids=[p.stem for p in SHIPPED_CELLS])
def test_solver_returns_the_largest_current_to_its_stated_resolution(cell_file: Path) -> None:
    """The solver's contract on random states, cold and warm-started: the bound holds at the
    returned current, and unless it is 0 or the cap the bound's excess there is below
    _TOLERANCE_V or the root lies within _BRACKET_A above it (the stop test reads the true
    excess, not the weight the Illinois step halves)."""
    params = load_cell_parameters(cell_file)
    cold = BatteryHorizonSolver(params)
    warm = BatteryHorizonSolver(params)
    rng = random.Random(2)
    surface = params.extensions is not None and params.extensions.surface_drop_s > 0.0
    binding = 0
    for _ in range(2500):
        soc, temp_c = rng.uniform(0.0, 1.0), rng.uniform(-20.0, 55.0)
        v_rc = [rng.uniform(-0.1, 0.15) for _ in range(params.n_rc)]
        horizon_s = rng.choice([2.0, 10.0, 30.0])
        discharge = rng.random() < 0.5
        bound_v = params.voltage_min_v if discharge else params.voltage_max_v
        cap_a = rng.uniform(1.0, 150.0)
        k, sigma = rng.choice([0.0, 2.0]), rng.uniform(0.0, 0.05)
        drop = rng.uniform(0.0, 0.05) if surface else 0.0
        args = (soc, temp_c, v_rc, horizon_s, bound_v, discharge)
        cold._last_root.clear()
        cold._binding.clear()
        for solver in (cold, warm):
            i_a, _ = solver.solve(*args, cap_a, k, sigma, drop)
            assert 0.0 <= i_a <= cap_a
            excess = _bound_excess_v(solver, *args, i_a, k, sigma, drop)
            state = (args, cap_a, k, sigma, drop, i_a, excess)
            if i_a > 0.0:
                assert excess >= 0.0, state
            if i_a < cap_a:
                more = _bound_excess_v(solver, *args, i_a + _BRACKET_A, k, sigma, drop)
                assert excess < _TOLERANCE_V or more < 0.0, state
                binding += i_a > 0.0
    assert binding > 1000  # the voltage bound binds in a good share of the states


@settings(max_examples=150, deadline=None)
@given(
    soc=st.floats(0.0, 1.0),
    temp=st.floats(-20.0, 60.0),
    v_rc=st.floats(-0.05, 0.1),
    dsoc=st.floats(0.0, 0.3),
    dtemp=st.floats(0.0, 20.0),
    dv=st.floats(0.0, 0.05),
)
# two solves of one root from different derating caps (the tables are clamped above 40 °C)
@example(soc=0.25, temp=45.0, v_rc=0.0, dsoc=0.0, dtemp=1.0, dv=0.0)
def test_limits_are_monotone_and_bounded(
    et17_settings: Settings, cell: CellParameters, soc: float, temp: float, v_rc: float,
    dsoc: float, dtemp: float, dv: float,
) -> None:
    lim = et17_settings.limits
    h = lim.horizons_s.index(lim.published_horizon_s)

    def dis(**kw: float) -> float:
        return _compute(et17_settings, cell, _pack(**kw)).horizon_discharge_a[h]

    # A voltage-bound limit is a root accepted once the bound holds with less than _TOLERANCE_V
    # to spare or within _BRACKET_A of the root: with dV/dI ≥ R0 per cell it is at most this many
    # pack amperes below the root, and two solves from different brackets (another temperature's
    # derating cap) may differ by as much.
    root_a = et17_settings.battery.n_parallel * (
        _TOLERANCE_V / float(cell.r0_ohm.values.min()) + _BRACKET_A)
    base = dis(soc=soc, temp_c=temp, v_rc=v_rc)
    assert 0.0 <= base <= lim.pack_discharge_max_a + 1e-9
    # More SoC never lowers the discharge limit.
    assert dis(soc=min(1.0, soc + dsoc), temp_c=temp, v_rc=v_rc) >= base - root_a
    # More polarisation (less voltage margin) never raises it.
    assert dis(soc=soc, temp_c=temp, v_rc=v_rc + dv) <= base + root_a
    # Hotter cells above 45 °C (less temperature headroom) never raise it.
    if temp >= 45.0:
        assert dis(soc=soc, temp_c=temp + dtemp, v_rc=v_rc) <= base + root_a
    out = _compute(et17_settings, cell, _pack(soc=soc, temp_c=temp, v_rc=v_rc))
    assert 0.0 <= out.charge_current_a <= lim.pack_charge_max_a + 1e-9
    assert all(0.0 <= m <= et17_settings.motor.max_current_a for m in out.motor_current_a)


def test_at_vmin_the_discharge_limit_is_zero(et17_settings: Settings, cell: CellParameters) -> None:
    v_min = et17_settings.battery.pack_voltage_min_v / et17_settings.battery.n_series
    soc = 0.5
    # Polarisation that puts the rest voltage exactly at V_min.
    v_rc = cell.ocv_v(soc, 25.0) - v_min
    out = _compute(et17_settings, cell, _pack(soc=soc, v_rc=v_rc))
    assert out.discharge_current_a == 0.0
    assert out.discharge_reason is Reason.VOLTAGE_MIN


def test_soc_floor_gives_the_limp_current(et17_settings: Settings, cell: CellParameters) -> None:
    out = _compute(et17_settings, cell, _pack(soc=0.05, v_rc=-0.2))  # voltage fine, SoC low
    assert out.discharge_current_a == pytest.approx(et17_settings.limits.limp_discharge_current_a)
    assert out.discharge_reason is Reason.SOC_MIN


def test_uncertainty_makes_limits_more_conservative(
    et17_settings: Settings, cell: CellParameters
) -> None:
    sure = _compute(et17_settings, cell, _pack(soc=0.15, soc_sigma=0.005))
    unsure = _compute(et17_settings, cell, _pack(soc=0.15, soc_sigma=0.03))
    assert unsure.discharge_current_a < sure.discharge_current_a


@pytest.mark.parametrize(
    ("pack_kw", "settings_kw", "motors", "expected_dis", "expected_motor"),
    [
        ({"soc": 0.8}, {}, [500.0, 500.0], Reason.HARDWARE_PACK, Reason.HARDWARE_MOTOR),
        ({"soc": 0.8, "temp_c": 57.0}, {}, [500.0, 500.0], Reason.CELL_TEMPERATURE, None),
        ({"soc": 0.8, "bms_discharge_limit_a": 77.0}, {}, [500.0, 500.0], Reason.BMS_LIMIT, None),
        ({"soc": 0.8}, {"pack_discharge_max_a": 900.0}, [500.0, 500.0], Reason.CELL_CURRENT, None),
        ({"soc": 0.11, "v_rc": -0.3}, {}, [500.0, 500.0], Reason.SOC_MIN, None),
        ({"soc": 0.15}, {}, [120.0, 500.0], Reason.VOLTAGE_MIN, Reason.MOTOR_THERMAL),
    ],
)
def test_reason_code_in_single_constraint_scenarios(
    et17_settings: Settings, cell: CellParameters, pack_kw: dict[str, float],
    settings_kw: dict[str, Any], motors: list[float], expected_dis: Reason,
    expected_motor: Reason | None,
) -> None:
    s = et17_settings
    if settings_kw:
        s = dataclasses.replace(s, limits=dataclasses.replace(s.limits, **settings_kw))
    out = _compute(s, cell, _pack(**pack_kw), motors)
    assert out.discharge_reason is expected_dis, out.discharge_candidates_a
    if expected_motor is not None:
        assert out.motor_reason[0] is expected_motor
    assert out.status is Status.OK


def test_charge_reasons_near_full(et17_settings: Settings, cell: CellParameters) -> None:
    out = _compute(et17_settings, cell, _pack(soc=0.999))
    assert out.charge_reason in (Reason.SOC_MAX, Reason.VOLTAGE_MAX)
    assert out.charge_current_a < 5.0
    out = _compute(et17_settings, cell, _pack(soc=0.5))
    assert out.charge_reason in (Reason.CELL_CURRENT, Reason.HARDWARE_PACK)


def test_fault_gives_safe_values_and_recovery_is_slew_limited(
    et17_settings: Settings, cell: CellParameters
) -> None:
    calc = PredictiveLimitCalculator(et17_settings, cell)
    motors = [MotorInputs(source=FixedMotor(500.0), fault=Reason.NONE) for _ in range(2)]
    pack = _pack(soc=0.8)
    for _ in range(500):
        out = calc.compute(pack, motors, 0.01, False)
    assert out.discharge_current_a == pytest.approx(et17_settings.limits.pack_discharge_max_a)
    pack.fault = Reason.STALE_BMS_PACKSTATE
    out = calc.compute(pack, motors, 0.01, False)
    assert out.discharge_current_a == et17_settings.limits.safe_discharge_current_a
    assert out.status is Status.FAULT and out.discharge_reason is Reason.STALE_BMS_PACKSTATE
    pack.fault = Reason.NONE
    rate = et17_settings.limits.increase_rate_a_per_s
    prev = out.discharge_current_a
    for _ in range(50):
        out = calc.compute(pack, motors, 0.01, False)
        assert out.discharge_current_a - prev <= rate * 0.01 + 1e-9
        prev = out.discharge_current_a
    assert out.discharge_reason is Reason.HARDWARE_PACK


def test_reason_hysteresis_stops_flapping(et17_settings: Settings, cell: CellParameters) -> None:
    calc = PredictiveLimitCalculator(et17_settings, cell)
    motors = [MotorInputs(source=FixedMotor(500.0), fault=Reason.NONE) for _ in range(2)]
    pack = _pack(soc=0.8)
    hw = et17_settings.limits.pack_discharge_max_a
    reasons = []
    for k in range(200):
        pack.bms_discharge_limit_a = hw + (0.3 if k % 2 else -0.3)  # within hysteresis_a
        reasons.append(calc.compute(pack, motors, 0.01, False).discharge_reason)
    assert len(set(reasons[10:])) == 1


def test_nan_inputs_never_raise_limits(et17_settings: Settings, cell: CellParameters) -> None:
    out = _compute(et17_settings, cell, _pack(soc=math.nan))
    assert out.discharge_current_a == 0.0 and out.status is Status.FAULT
    out = _compute(et17_settings, cell, _pack(soc=0.8, cell_temp_max_c=math.nan))
    assert out.discharge_current_a == 0.0  # an untrusted temperature derates to zero


def test_temperature_steps_do_not_make_the_derated_limit_chatter(
    et17_settings: Settings, cell: CellParameters
) -> None:
    """BMS temperature flipping between two 1 °C steps inside the derating slope: the limit
    follows the hotter step at once and stays there (deadband), instead of chattering."""
    calc = PredictiveLimitCalculator(et17_settings, cell)
    motors = [MotorInputs(source=FixedMotor(500.0), fault=Reason.NONE) for _ in range(2)]
    pack = _pack(soc=0.8, temp_c=50.0)
    values = []
    for k in range(400):
        t = 50.0 if k % 2 else 51.0
        pack.cell_temp_max_c = pack.cell_temp_min_c = pack.model_temp_c = t
        values.append(calc.compute(pack, motors, 0.01, False).discharge_current_a)
    tail = values[200:]
    assert max(tail) - min(tail) < 1e-9
    assert out_is_51(values[-1], et17_settings, cell)
    # A real cool-down of more than the deadband releases the derating.
    for _ in range(300):
        pack.cell_temp_max_c = pack.cell_temp_min_c = pack.model_temp_c = 48.0
        last = calc.compute(pack, motors, 0.01, False).discharge_current_a
    assert last > values[-1] + 1.0


def out_is_51(value: float, settings_: Settings, cell: CellParameters) -> bool:
    ref = _compute(settings_, cell, _pack(soc=0.8, temp_c=51.0)).discharge_current_a
    return abs(value - ref) < 1e-6


def test_hold_published_motor_limit_ends_within_half_kelvin_of_tmax(
    et17_settings: Settings, cell: CellParameters
) -> None:
    """Through the runtime MotorEstimator and the calculator: heat a motor, publish its limit,
    hold that RMS current for the motor horizon in a copy of the network."""
    import copy

    from controller.runtime.motor_estimator import load_motor_estimators

    motors = load_motor_estimators(et17_settings)
    m = motors[0]
    m.coolant_temp_c = 30.0
    m.model.reset(30.0)
    while m.model.hottest_temp_c < 90.0:  # hot at 200 A, still below T_max
        m.model.step(200.0, 30.0)
    calc = PredictiveLimitCalculator(et17_settings, cell)
    inputs = [MotorInputs(source=mm, fault=Reason.NONE) for mm in motors]
    out = calc.compute(_pack(soc=0.8), inputs, 1e6, True)
    assert out.motor_reason[0] is Reason.MOTOR_THERMAL
    i_lim = out.motor_current_a[0]
    sim = copy.deepcopy(m.model)
    steps = round(et17_settings.limits.motor_horizon_s / et17_settings.loop.period_s)
    peak = sim.hottest_temp_c
    for _ in range(steps):
        sim.step(i_lim, 30.0)
        peak = max(peak, sim.hottest_temp_c)
    t_max = et17_settings.motor.t_max_c
    assert t_max - 0.5 <= peak <= t_max + 0.5, (i_lim, peak)


def test_battery_limit_split_equal_and_by_demand(et17_settings: Settings) -> None:
    """SetMaxDcCurrent per inverter: equal halves, or in proportion to each inverter's DC
    current ("demand"); the two always add up to the published pack limit."""
    from sim_harness.frames import FrameFactory
    from sim_harness.sil import SilRig

    db = load_dbc(REPO / "dbc" / "dti_hv500.dbc")
    set_dc = db.get_message_by_name("SetMaxDcCurrent")

    def dc_commands(rig: SilRig) -> dict[int, float]:
        out: dict[int, float] = {}
        for frames in rig.sent[-20:]:
            for f in frames:
                if f.arbitration_id & ~0xFF == set_dc.frame_id:
                    out[f.arbitration_id & 0xFF] = decode_signals(set_dc, f.data)["Max_DC_Current"]
        return out

    for split in ("equal", "demand"):
        settings = dataclasses.replace(
            et17_settings, limits=dataclasses.replace(et17_settings.limits, split=split))
        rig = SilRig(settings)
        rig.plant.pack_current_a = 80.0

        def skew(frame: can.Message, ff: FrameFactory = rig.ff) -> list[can.Message]:
            if frame.arbitration_id == (0x2100 | 0x15):  # RR: a quarter of the pack current
                return [ff.inverter_current(frame.timestamp, "RR", 40.0, 20.0)]
            if frame.arbitration_id == (0x2100 | 0x14):
                return [ff.inverter_current(frame.timestamp, "RL", 120.0, 60.0)]
            return [frame]

        rig.frame_filter = skew
        rig.run(3.0)
        out = rig.tick()
        cmds = dc_commands(rig)
        assert sum(cmds.values()) == pytest.approx(out.discharge_current_a, abs=0.3)
        if split == "equal":
            assert cmds[0x14] == pytest.approx(cmds[0x15], abs=0.2)
        else:
            assert cmds[0x14] == pytest.approx(3 * cmds[0x15], rel=0.02)
