"""Per-motor runtime wrapper of the stator-tooth thermal network.

Runs the network every tick on the measured RMS phase current and the coolant temperature, and
answers the limit calculator's question: the largest constant RMS current over the horizon that
keeps the hottest node ≤ T_max. Where the inverter reports a motor temperature, the difference
between it and the model's sensor-location node is kept as a model-health signal (the model is
never silently corrected).

RMS current: ``phase_current_rms_a_<inv>`` when mapped, else the inverter's peak AC current
(DTI "Apk") converted with the motor file's explicit ``peak_to_rms × pwm_ripple_factor``. When the
inverter is stale the last current is held (not zero, which would cool the model).
"""

from __future__ import annotations

import math

from controller.config.settings import Settings
from controller.thermal.model import MotorThermalModel
from controller.thermal.params import MotorThermalParameters, load_motor_thermal_parameters
from controller.thermal.predictor import max_constant_current_a, prepare_horizons

#: |measured − model sensor node| above which the model is reported unhealthy [K].
HEALTH_TOLERANCE_K = 10.0
#: Upper bound on catch-up periods run in one tick (a clock jump must not freeze the loop).
MAX_CATCH_UP_STEPS = 10_000


class MotorEstimator:
    """Thermal state of one motor, updated from the snapshot every tick."""

    def __init__(
        self,
        name: str,
        inverter: str,
        params: MotorThermalParameters,
        dt_s: float,
        initial_temp_c: float,
        snapshot_index: dict[str, int],
    ) -> None:
        self.name = name
        self.params = params
        self.model = MotorThermalModel(params, dt_s, initial_temp_c)
        self.dt_s = dt_s
        self._conv = params.current
        suffix = "_" + inverter.lower()
        self._i_peak = snapshot_index.get("phase_current_peak_a" + suffix, -1)
        self._i_rms = snapshot_index.get("phase_current_rms_a" + suffix, -1)
        self._i_coolant = snapshot_index.get("coolant_temp_c" + suffix, -1)
        self._i_motor_temp = snapshot_index.get("motor_temp_c" + suffix, -1)
        self._i_speed = snapshot_index.get("motor_speed_rpm" + suffix, -1)
        self.speed_rpm = 0.0
        self.i_rms_a = 0.0
        self.coolant_temp_c = initial_temp_c
        self.sensor_error_k = math.nan
        self._initialised = initial_temp_c > -273.0

    def update(self, values: list[float], dt_s: float, inputs_fresh: bool) -> None:
        """Advance the network by ``dt_s`` with this tick's inputs."""
        self.read_inputs(values, inputs_fresh)
        if dt_s > 0.0:
            # The network is discretised once for the loop period; a longer tick (after a stall)
            # runs as many periods as elapsed, so the model never falls behind real time.
            n = round(dt_s / self.dt_s)
            step = self.model.step
            for _ in range(min(max(n, 1), MAX_CATCH_UP_STEPS)):
                step(self.i_rms_a, self.coolant_temp_c, self.speed_rpm)
        self.compare_sensor(values)

    def read_inputs(self, values: list[float], inputs_fresh: bool) -> None:
        """Take this tick's RMS current, coolant temperature and speed from the snapshot (the last
        valid values are held while the inverter is stale or a value is NaN)."""
        if inputs_fresh:
            if self._i_rms >= 0:
                i = values[self._i_rms]
                self.i_rms_a = abs(i) if i == i else self.i_rms_a
            elif self._i_peak >= 0:
                i = values[self._i_peak]
                self.i_rms_a = self._conv.rms_from_peak_a(i) if i == i else self.i_rms_a
            if self._i_coolant >= 0:
                c = values[self._i_coolant]
                if c == c:
                    self.coolant_temp_c = c
            if self._i_speed >= 0:
                n_rpm = values[self._i_speed]
                if n_rpm == n_rpm:
                    self.speed_rpm = n_rpm
            if not self._initialised and self.coolant_temp_c == self.coolant_temp_c:
                # Cold start: the motor has soaked to the coolant temperature.
                self.model.reset(self.coolant_temp_c)
                self._initialised = True

    def compare_sensor(self, values: list[float]) -> None:
        """Model-health signal: measured motor temperature − the model's sensor node [K]."""
        if self._i_motor_temp >= 0:
            measured = values[self._i_motor_temp]
            self.sensor_error_k = (
                measured - self.model.sensor_temp_c if measured == measured else math.nan
            )

    @property
    def hottest_temp_c(self) -> float:
        """Hottest node temperature [°C]."""
        return self.model.hottest_temp_c

    @property
    def healthy(self) -> bool:
        """Model and sensor agree within the tolerance (True where there is no sensor)."""
        e = self.sensor_error_k
        return e != e or abs(e) <= HEALTH_TOLERANCE_K

    def rms_to_peak(self, i_rms_a: float) -> float:
        """The inverter's peak-current equivalent of an RMS limit [A]."""
        return i_rms_a / self._conv.factor

    def max_constant_current_a(self, horizon_s: float, t_max_c: float) -> float:
        """Largest constant RMS current over ``horizon_s`` keeping the hottest node ≤ T_max."""
        return max_constant_current_a(
            self.model, self.coolant_temp_c, horizon_s, t_max_c, speed_rpm=self.speed_rpm
        )


def load_motor_estimators(
    settings: Settings, snapshot_index: dict[str, int] | None = None
) -> list[MotorEstimator]:
    """One estimator per configured motor unit, from the motor thermal parameter file."""
    if not settings.motor.units:
        return []
    params = load_motor_thermal_parameters(settings.resolve(settings.motor.thermal_params))
    index = snapshot_index or {n: i for i, n in enumerate(settings.inputs)}
    estimators = [
        MotorEstimator(
            u.name, u.inverter, params, settings.loop.period_s, settings.motor.initial_temp_c, index
        )
        for u in settings.motor.units
    ]
    # Build the predictor's horizon table now, not inside the first control tick (all units
    # share one network, hence one table).
    prepare_horizons(estimators[0].model, (settings.limits.motor_horizon_s,))
    return estimators
