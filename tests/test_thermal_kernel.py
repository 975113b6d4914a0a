"""The native copper-only thermal kernel gives the generated kernel's floats, bit for bit."""

from __future__ import annotations

import random
from typing import Any

from controller.thermal.model import MotorThermalModel, compile_pair_step, compile_step
from controller.thermal.params import load_motor_thermal_parameters


def _model(settings: Any) -> MotorThermalModel:
    params = load_motor_thermal_parameters(settings.resolve(settings.motor.thermal_params))
    return MotorThermalModel(params, settings.loop.period_s, 30.0)


def test_native_step_equals_generated(et17_settings: Any) -> None:
    m = _model(et17_settings)
    assert m.copper_only
    native = compile_step(m.network, m.discrete, native=True)
    generated = compile_step(m.network, m.discrete, native=False)
    rng = random.Random(7)
    xa = xb = m.x
    for _ in range(3000):
        i2 = rng.uniform(0.0, 400.0) ** 2
        tc = rng.uniform(-20.0, 80.0)
        xa, xb = native(xa, i2, tc), generated(xb, i2, tc)
        assert xa == xb
    assert max(xa) > 40.0, "the run should heat the network"


def test_native_pair_equals_generated(et17_settings: Any) -> None:
    a, b = _model(et17_settings), _model(et17_settings)
    native = compile_pair_step(a, b, native=True)
    generated = compile_pair_step(a, b, native=False)
    rng = random.Random(11)
    s1 = s2 = (a.x, b.x)
    for _ in range(2000):
        args = (rng.uniform(0.0, 300.0) ** 2, rng.uniform(0.0, 60.0),
                rng.uniform(0.0, 300.0) ** 2, rng.uniform(0.0, 60.0))
        s1 = native(s1[0], args[0], args[1], s1[1], args[2], args[3])
        s2 = generated(s2[0], args[0], args[1], s2[1], args[2], args[3])
        assert s1 == s2
