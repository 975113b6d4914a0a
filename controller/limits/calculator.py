"""The limit calculator: battery and motor limits from the estimators' state, with reasons.

Per tick, for the published horizon (the other configured horizons are refreshed at the estimator
rate and kept for diagnostics), the discharge and charge current limits are the minimum over:

- ``HARDWARE_PACK``: the configured pack maxima;
- ``CELL_CURRENT`` / ``CELL_TEMPERATURE``: cell rating × Np, derated over cell temperature;
- ``VOLTAGE_MIN`` / ``VOLTAGE_MAX``: the largest constant current over the horizon keeping the
  predicted terminal voltage minus (plus) the margin k·σ_V inside the pack bounds (ECM state,
  closed form; σ_V combines the EKF's SoC σ through the OCV curve with the cell file's model
  error, :mod:`controller.limits.battery_limits`), from the SoC estimate itself;
- ``SOC_MIN`` / ``SOC_MAX``: the current that reaches the SoC floor (ceiling) at the horizon's end
  from SoC ∓ k·σ, with the floor as a hard stop except a limp current;
- ``BMS_LIMIT``: the BMS's own DCL/CCL when mapped and enabled.

Powers are the current limit × the predicted terminal voltage at that current at the horizon's end
on the bound's side of the voltage margin (minus k·σ_V for discharge, plus for charge).
Motor limits: the largest constant RMS current keeping the hottest node ≤ T_max over the motor
horizon, bounded by the motor maximum. A fault (stale or implausible input) gives the configured
safe values with the fault's reason; increases are slew-limited, decreases immediate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from controller.battery.params import CellParameters
from controller.config.settings import Settings
from controller.limits.battery_limits import BatteryHorizonSolver
from controller.limits.combine import ReasonedMinimum, SlewLimiter
from controller.limits.derating import Derating
from controller.limits.reasons import Reason, Status

_S_PER_H = 3600.0


@dataclass(slots=True)
class PackInputs:
    """What the limits read about the pack this tick (cell-level model state)."""

    fault: Reason = Reason.CONTROLLER_FAULT  # not NONE until the estimator has state
    degraded: Reason = Reason.NONE
    soc: float = math.nan
    soc_sigma: float = math.nan
    v_rc_v: list[float] = field(default_factory=lambda: [0.0, 0.0])
    surface_soc_drop: float = 0.0  # Δz of the surface-concentration state [fraction]
    model_temp_c: float = 25.0
    cell_temp_max_c: float = math.nan
    cell_temp_min_c: float = math.nan
    bms_discharge_limit_a: float = math.nan
    bms_charge_limit_a: float = math.nan


class MotorLimitSource(Protocol):
    """The thermal predictor of one motor."""

    def max_constant_current_a(self, horizon_s: float, t_max_c: float) -> float:
        """Largest constant RMS phase current [A] keeping the hottest node ≤ ``t_max_c``."""
        ...


@dataclass(slots=True)
class MotorInputs:
    """One motor this tick."""

    source: MotorLimitSource
    fault: Reason = Reason.CONTROLLER_FAULT


@dataclass(slots=True)
class LimitOutput:
    """Published limits (pack: A, kW; motors: A rms) and the reason binding each."""

    discharge_current_a: float = 0.0
    charge_current_a: float = 0.0
    discharge_power_kw: float = 0.0
    charge_power_kw: float = 0.0
    discharge_reason: Reason = Reason.CONTROLLER_FAULT
    charge_reason: Reason = Reason.CONTROLLER_FAULT
    status: Status = Status.FAULT
    motor_current_a: list[float] = field(default_factory=list)
    motor_reason: list[Reason] = field(default_factory=list)
    #: Unslewed discharge/charge current limit per configured horizon [A] (diagnostics).
    horizon_discharge_a: list[float] = field(default_factory=list)
    horizon_charge_a: list[float] = field(default_factory=list)
    #: Candidate value of every discharge constraint this tick [A] (diagnostics: margins).
    discharge_candidates_a: dict[Reason, float] = field(default_factory=dict)
    charge_candidates_a: dict[Reason, float] = field(default_factory=dict)


class LimitCalculator(Protocol):
    """Interface of a limit calculator."""

    def compute(
        self, pack: PackInputs, motors: list[MotorInputs], dt_s: float, refresh_all_horizons: bool
    ) -> LimitOutput:
        """Compute this tick's limits (the returned object is reused between ticks).

        ``refresh_all_horizons`` starts an estimator-rate cycle: the motors' thermal predictors
        and the non-published battery horizons are refreshed over the following ticks.
        """
        ...


class PredictiveLimitCalculator:
    """Predictive limits over horizons (see the module docstring)."""

    def __init__(self, settings: Settings, cell: CellParameters) -> None:
        b, lim = settings.battery, settings.limits
        self.settings = settings
        self.cell = cell
        self.ns = b.n_series
        self.np = b.n_parallel
        self.cell_v_min = max(b.pack_voltage_min_v / b.n_series, cell.voltage_min_v)
        self.cell_v_max = min(b.pack_voltage_max_v / b.n_series, cell.voltage_max_v)
        self.solver = BatteryHorizonSolver(cell)
        self._derating = Derating(lim.derating)
        self.horizons_s = list(lim.horizons_s)
        self.published_index = self.horizons_s.index(lim.published_horizon_s)
        self.motor_t_max_c = settings.motor.t_max_c
        self.motor_max_a = settings.motor.max_current_a
        n_m = len(settings.motor.units)
        self.out = LimitOutput(
            motor_current_a=[0.0] * n_m,
            motor_reason=[Reason.CONTROLLER_FAULT] * n_m,
            horizon_discharge_a=[0.0] * len(self.horizons_s),
            horizon_charge_a=[0.0] * len(self.horizons_s),
        )
        self._dis_min = ReasonedMinimum(lim.hysteresis_a)
        self._chg_min = ReasonedMinimum(lim.hysteresis_a)
        self._motor_min = [ReasonedMinimum(lim.hysteresis_a) for _ in range(n_m)]
        rate = lim.increase_rate_a_per_s
        kw_rate = rate * b.pack_voltage_max_v / 1000.0
        self._slew_dis = SlewLimiter(rate)
        self._slew_chg = SlewLimiter(rate)
        self._slew_dis_kw = SlewLimiter(kw_rate)
        self._slew_chg_kw = SlewLimiter(kw_rate)
        self._slew_motor = [SlewLimiter(lim.motor_increase_rate_a_per_s) for _ in range(n_m)]
        self._motor_thermal_a = [math.nan] * n_m
        self._phase = 1 << 30
        # Per direction: hardware max, cell rating × Np, floor current, cell voltage bound,
        # SoC reason, voltage reason.
        self._discharge = (lim.pack_discharge_max_a, cell.max_discharge_current_a * self.np,
                           lim.limp_discharge_current_a, self.cell_v_min, Reason.SOC_MIN,
                           Reason.VOLTAGE_MIN)
        self._charge = (lim.pack_charge_max_a, cell.max_charge_current_a * self.np, 0.0,
                        self.cell_v_max, Reason.SOC_MAX, Reason.VOLTAGE_MAX)
        self._k_sigma = lim.soc_sigma_k
        self._soc_min = b.soc_min_fraction
        self._soc_max = b.soc_max_fraction
        self._use_bms = lim.use_bms_limits
        self._deadband_k = lim.derating_deadband_k
        self._held_t_hi = math.nan
        self._held_t_lo = math.nan
        self._held_t_changed = True
        self._derate = 0.0

    # ------------------------------------------------------------------ battery
    def _battery_limit(
        self,
        pack: PackInputs,
        horizon_s: float,
        discharge: bool,
        derate: float,
        candidates: dict[Reason, float] | None,
        rm: ReasonedMinimum | None,
    ) -> tuple[float, float]:
        """(pack current limit [A], predicted pack voltage at it [V]) for one horizon.

        ``derate``: the cell-temperature derating fraction (computed once per tick).
        """
        hw, cand_cell, floor_a, bound_v, soc_reason, v_reason = (
            self._discharge if discharge else self._charge
        )
        npar = self.np
        temp = pack.model_temp_c
        sigma = pack.soc_sigma
        if sigma != sigma:
            sigma = 1.0  # unknown uncertainty: the widest (a NaN σ never yields a higher limit)
        k_sigma = self._k_sigma * sigma
        if discharge:
            soc_eff = pack.soc - k_sigma
            headroom = soc_eff - self._soc_min
            bms = pack.bms_discharge_limit_a
        else:
            soc_eff = pack.soc + k_sigma
            headroom = self._soc_max - soc_eff
            bms = pack.bms_charge_limit_a
        use_bms = self._use_bms and bms == bms
        q_ah = self.solver.slice_at(temp).capacity_ah
        cand_temp = cand_cell * derate
        soc_a = headroom * q_ah * _S_PER_H / horizon_s * npar if headroom > 0.0 else 0.0
        if soc_a < floor_a:
            soc_a = floor_a
        cap = hw  # = min(hw, cand_temp, soc_a[, bms]) without the call
        if cand_temp < cap:
            cap = cand_temp
        if soc_a < cap:
            cap = soc_a
        if use_bms and bms < cap:
            cap = bms
        if cap < 0.0:
            cap = 0.0
        soc = pack.soc
        soc_for_v = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
        i_cell, v_cell = self.solver.solve(
            soc_for_v, temp, pack.v_rc_v, horizon_s, bound_v, discharge, cap / npar,
            self._k_sigma, sigma, pack.surface_soc_drop,
        )
        limit = i_cell * npar
        v_a = limit if limit < cap else math.inf  # inf: the voltage does not bind
        if rm is not None:
            rm.start(hw, Reason.HARDWARE_PACK)
            rm.offer(cand_cell, Reason.CELL_CURRENT)
            if derate < 1.0:
                rm.offer(cand_temp, Reason.CELL_TEMPERATURE)
            rm.offer(soc_a, soc_reason)
            rm.offer(v_a, v_reason)
            if use_bms:
                rm.offer(bms, Reason.BMS_LIMIT)
        if candidates is not None:
            candidates[Reason.HARDWARE_PACK] = hw
            candidates[Reason.CELL_CURRENT] = cand_cell
            candidates[Reason.CELL_TEMPERATURE] = cand_temp
            candidates[soc_reason] = soc_a
            candidates[v_reason] = v_a
            candidates[Reason.BMS_LIMIT] = bms if self._use_bms else math.nan
        return limit, v_cell * self.ns

    # ------------------------------------------------------------------ main
    def compute(
        self, pack: PackInputs, motors: list[MotorInputs], dt_s: float, refresh_all_horizons: bool
    ) -> LimitOutput:
        """Compute this tick's limits into the reused :class:`LimitOutput`."""
        out = self.out
        lim = self.settings.limits
        self._phase = 0 if refresh_all_horizons else self._phase + 1
        phase = self._phase
        status = Status.OK
        reason: Reason
        if pack.fault is not Reason.NONE:
            reason, status = pack.fault, Status.FAULT
        elif pack.degraded is not Reason.NONE:
            reason, status = pack.degraded, Status.DEGRADED
        elif pack.soc != pack.soc:
            reason, status = Reason.CONTROLLER_FAULT, Status.FAULT
        else:
            reason = Reason.NONE
        if reason is not Reason.NONE:
            dis_a, chg_a = lim.safe_discharge_current_a, lim.safe_charge_current_a
            v_nom = self.settings.battery.pack_voltage_min_v
            dis_kw, chg_kw = dis_a * v_nom / 1000.0, chg_a * v_nom / 1000.0
            out.discharge_reason = out.charge_reason = reason
            self._dis_min.force(reason)
            self._chg_min.force(reason)
        else:
            h_pub = self.horizons_s[self.published_index]
            # A NaN cell temperature is untrusted and derates to zero (Derating.fraction).
            # Deadband towards release: hotter (max) or colder (min) counts at once, the way back
            # only after derating_deadband_k (NaN passes through and derates to zero).
            t_hi, t_lo, band = pack.cell_temp_max_c, pack.cell_temp_min_c, self._deadband_k
            held = self._held_t_hi
            if not (held - band < t_hi <= held):
                self._held_t_hi = t_hi
                self._held_t_changed = True
            held = self._held_t_lo
            if not (held <= t_lo < held + band):
                self._held_t_lo = t_lo
                self._held_t_changed = True
            if self._held_t_changed:  # the fraction only moves with a held temperature
                f_hi = self._derating.fraction(self._held_t_hi)
                f_lo = self._derating.fraction(self._held_t_lo)
                self._derate = f_hi if f_hi < f_lo else f_lo
                self._held_t_changed = False
            derate = self._derate
            dis_a, dis_v = self._battery_limit(
                pack, h_pub, True, derate, out.discharge_candidates_a, self._dis_min
            )
            chg_a, chg_v = self._battery_limit(
                pack, h_pub, False, derate, out.charge_candidates_a, self._chg_min
            )
            _, out.discharge_reason = self._dis_min.finish()
            _, out.charge_reason = self._chg_min.finish()
            dis_kw = dis_a * dis_v / 1000.0
            chg_kw = chg_a * chg_v / 1000.0
            out.horizon_discharge_a[self.published_index] = dis_a
            out.horizon_charge_a[self.published_index] = chg_a
            # The estimator-rate work is spread over consecutive ticks (motor m's predictor at
            # phase m, the other horizons after them) so no single tick carries all of it.
            if phase == len(motors):
                for k, h in enumerate(self.horizons_s):
                    if k != self.published_index:
                        out.horizon_discharge_a[k] = self._battery_limit(
                            pack, h, True, derate, None, None
                        )[0]
                        out.horizon_charge_a[k] = self._battery_limit(
                            pack, h, False, derate, None, None
                        )[0]
        out.discharge_current_a = self._slew_dis.update(dis_a, dt_s)
        out.charge_current_a = self._slew_chg.update(chg_a, dt_s)
        out.discharge_power_kw = self._slew_dis_kw.update(dis_kw, dt_s)
        out.charge_power_kw = self._slew_chg_kw.update(chg_kw, dt_s)
        for m, motor in enumerate(motors):
            rm = self._motor_min[m]
            if motor.fault is not Reason.NONE:
                target = lim.safe_motor_current_a
                out.motor_reason[m] = motor.fault
                rm.force(motor.fault)
                self._motor_thermal_a[m] = math.nan  # recompute as soon as the fault clears
                if status is Status.OK:
                    status = Status.DEGRADED
            else:
                # The thermal predictor is refreshed at the estimator rate (thermal time
                # constants are seconds to minutes) and held in between.
                thermal = self._motor_thermal_a[m]
                if phase == m or thermal != thermal:
                    thermal = motor.source.max_constant_current_a(
                        lim.motor_horizon_s, self.motor_t_max_c
                    )
                    self._motor_thermal_a[m] = thermal
                target, out.motor_reason[m] = rm.of_two(
                    self.motor_max_a, Reason.HARDWARE_MOTOR, thermal, Reason.MOTOR_THERMAL
                )
            out.motor_current_a[m] = self._slew_motor[m].update(target, dt_s)
        out.status = status
        return out
