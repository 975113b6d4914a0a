"""The controller: one call of :meth:`Controller.step` is one control tick.

Receive-side: :meth:`Controller.receive` decodes a frame into the snapshot (mapped frames only).
Per tick: input health (staleness, implausibility, voltage validity) → battery EKF → motor thermal
networks → limits → encoded output frames. The same object runs on the car (driven by the
fixed-step loop on the monotonic clock), in replay and in the simulator (driven in simulated time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from time import perf_counter_ns
from typing import Any

import can
from cantools.database.can import Database

from controller.battery.params import CellParameters, load_cell_parameters
from controller.config.settings import PACK_INPUTS, Settings
from controller.limits.calculator import (
    LimitCalculator,
    LimitOutput,
    MotorInputs,
    PackInputs,
    PredictiveLimitCalculator,
)
from controller.limits.reasons import Reason, Status
from controller.runtime.battery_estimator import BatteryEstimator
from controller.runtime.motor_estimator import MotorEstimator, load_motor_estimators
from controller.runtime.outputs import OutputFrames
from controller.runtime.signal_map import SignalMap
from controller.thermal.model import MotorThermalPair
from controller.vehicle.range_estimator import RangeEstimator

#: Inputs whose staleness faults the pack limits (the rest of PACK_INPUTS are advisory only).
PACK_GROUP_INPUTS = frozenset(PACK_INPUTS) - {"ambient_temp_c", "vehicle_speed_mps"}


@dataclass
class ControllerCounters:
    """Tick-level counts (frame and bus counts live in the signal map and the bus I/O)."""

    ticks: int = 0
    faults: int = 0
    degraded: int = 0
    estimator_errors: int = 0
    clock_jumps: int = 0
    implausible_ticks: int = 0


class Controller:
    """Inputs → estimators → limits → output frames, one tick at a time."""

    def __init__(
        self,
        settings: Settings,
        db: Database,
        cell: CellParameters | None = None,
        motors: list[MotorEstimator] | None = None,
        calculator: LimitCalculator | None = None,
    ) -> None:
        self.settings = settings
        self.signal_map = SignalMap(settings, db)
        self.snapshot = self.signal_map.snapshot
        self.cell = (
            cell
            if cell is not None
            else load_cell_parameters(settings.resolve(settings.battery.cell_params))
        )
        self.battery = BatteryEstimator(settings, self.cell)
        self.motors = motors if motors is not None else load_motor_estimators(settings)
        self.calculator: LimitCalculator = (
            calculator if calculator is not None else PredictiveLimitCalculator(settings, self.cell)
        )
        self.outputs = OutputFrames(settings, db)
        self.counters = ControllerCounters()
        #: Set by the service while the bus refuses our frames (``BusIO.tx_stalled``).
        self.output_stalled = False
        self.pack_inputs = PackInputs(v_rc_v=[0.0] * self.cell.n_rc)
        self.motor_inputs = [MotorInputs(source=m) for m in self.motors]
        self.last_output: LimitOutput | None = None
        #: Benchmarks set this to a list of 5 ints: perf_counter_ns at the start of the tick,
        #: after the battery, after the motors, after the limits, after encoding. None: off.
        self.stage_ns: list[int] | None = None
        self._last_step_s: float | None = None
        self._elapsed_periods = 0
        self._next_slow_periods = 0
        #: Whether the current tick runs the estimator-rate work (set by _compute_limits).
        self._slow_tick = False
        #: Pack power [W] for the range estimate (0 while the voltage is not valid).
        self._pack_power_w = 0.0
        self._slow_every = max(1, round(settings.loop.estimator_period_s / settings.loop.period_s))
        self._split_equal = settings.limits.split == "equal"
        self._period_s = settings.loop.period_s
        self._build_health_tables()
        self._bind_inputs()
        self._set_up_cross_checks()
        n_m = len(self.motors)
        self._inv_dc = [0.0] * n_m
        self._inv_dcb = [0.0] * n_m
        self._inv_ac = [0.0] * n_m
        self._motor_reason_int = [0] * n_m
        self._winding = [0.0] * n_m
        self._margin = [0.0] * n_m
        e = settings.energy
        self.range = RangeEstimator(e.lap_length_m, e.race_distance_m or None)
        #: wheel speed [m/s] per motor rpm
        self._mps_per_rpm = 2.0 * math.pi / 60.0 / e.gear_ratio * e.wheel_radius_m
        self._pack_energy_wh = settings.battery.energy_kwh * 1000.0
        self._motor_pair = (
            MotorThermalPair(self.motors[0].model, self.motors[1].model)
            if len(self.motors) == 2
            and all(m.model.copper_only and m.dt_s == self._period_s for m in self.motors)
            else None
        )

    # ------------------------------------------------------------------ set-up
    def _bind_inputs(self) -> None:
        """Snapshot positions of the inputs the tick reads (-1: not mapped)."""
        s = self.snapshot
        units = self.settings.motor.units
        self._i_current = s.index("pack_current_a")
        self._i_voltage = s.index("pack_voltage_v")
        self._i_tmax = s.index("cell_temp_max_c")
        self._i_tmin = s.index("cell_temp_min_c")
        self._i_dcl = s.index("bms_discharge_limit_a")
        self._i_ccl = s.index("bms_charge_limit_a")
        self._i_dc_inv = [s.index(f"dc_current_a_{u.inverter.lower()}") for u in units]
        self._i_speed = s.index("vehicle_speed_mps")
        self._i_rpm = [s.index(f"motor_speed_rpm_{u.inverter.lower()}") for u in units]
        self._i_dc_link = [
            i for i in (s.index(f"dc_link_voltage_v_{u.inverter.lower()}") for u in units)
            if i >= 0
        ]
        # The current cross-check needs every inverter's DC current.
        self._i_dc_check = self._i_dc_inv if all(i >= 0 for i in self._i_dc_inv) else []
        self._i_cell_lo = s.index("cell_voltage_min_v")
        self._i_cell_hi = s.index("cell_voltage_max_v")

    def _set_up_cross_checks(self) -> None:
        """Tolerances of the redundant-measurement checks and the stand-ins for a stale BMS
        current (see :meth:`_cross_check_failed`, :meth:`_fallback_current_a`)."""
        settings = self.settings
        self._fresh_window_s = (
            max(m.timeout_s for m in self.signal_map.messages) if self.signal_map.messages else 1.0
        )
        self._mismatch_since_s = math.nan
        self._voltage_valid_min_v = settings.battery.voltage_valid_min_v
        self._n_series = settings.battery.n_series
        p = settings.plausibility
        self._current_mismatch_a = p.current_mismatch_a
        self._voltage_mismatch_v = p.voltage_mismatch_v
        self._cell_sum_mismatch_v = p.cell_sum_mismatch_v
        self._mismatch_persist_s = p.persist_s
        # Stand-ins for a stale BMS current: the inputs' own message timeouts.
        inputs, messages = settings.inputs, settings.messages
        self._current_timeout_s = (
            messages[inputs["pack_current_a"].message].timeout_s
            if "pack_current_a" in inputs
            else 0.0
        )
        names = self.snapshot.names
        self._dc_inputs = [
            (i, messages[inputs[names[i]].message].timeout_s) for i in self._i_dc_check
        ]
        self._unknown_current_sigma_a = settings.limits.pack_discharge_max_a
        # the inverters' sum misses the auxiliary loads: the cross-check tolerance bounds that
        # (with the check disabled nothing bounds it: the stand-in counts as unknown)
        self._inverter_sum_sigma_a = (
            p.current_mismatch_a if p.current_mismatch_a > 0.0 else self._unknown_current_sigma_a
        )

    def _build_health_tables(self) -> None:
        """Which mapped messages feed the pack limits and which feed each motor."""
        inputs = self.settings.inputs
        units = self.settings.motor.units
        pack: list[tuple[int, float, Reason]] = []
        motor: list[list[tuple[int, float, Reason]]] = [[] for _ in units]
        for m in self.signal_map.messages:
            names = [n for n, mp in inputs.items() if mp.message == m.name]
            entry = (m.message_index, m.timeout_s, m.stale_reason)
            if any(n in PACK_GROUP_INPUTS for n in names):
                pack.append(entry)
            for k, unit in enumerate(units):
                suffix = "_" + unit.inverter.lower()
                if any(n.endswith(suffix) for n in names):
                    motor[k].append(entry)
        #: Per group: (message index, timeout [s], stale reason) of every message feeding it.
        self._pack_messages = tuple(pack)
        self._motor_messages = [tuple(g) for g in motor]
        self._message_stamps = self.signal_map.message_stamps_s

    # ------------------------------------------------------------------ receive
    def receive(self, msg: can.Message, now_s: float) -> None:
        """Decode one received frame (unmapped frames are counted and ignored).

        python-can does not enforce its field types: an interface or a reader may hand over 0/1
        for the flags, numpy integers for the ID, ``bytes``, a ``memoryview`` or a list for the
        data. They are coerced here; a frame whose fields cannot be is counted as a decode error
        and dropped, never an exception out of the loop (the compiled build checks types)."""
        m: Any = msg
        try:
            if m.is_error_frame or m.is_remote_frame:
                return
            data = m.data
            if not isinstance(data, (bytes, bytearray)):
                data = bytes(data)
            self.signal_map.ingest(int(m.arbitration_id), bool(m.is_extended_id), data, now_s)
        except (TypeError, ValueError, OverflowError):
            self.signal_map.counters.decode_error += 1

    # ------------------------------------------------------------------ health
    def _group_fault(self, group: tuple[tuple[int, float, Reason], ...], now_s: float) -> Reason:
        """The stale reason of the first message of ``group`` older than its timeout."""
        stamps = self._message_stamps
        for idx, timeout_s, reason in group:
            if now_s - stamps[idx] > timeout_s:
                return reason
        return Reason.NONE

    # ------------------------------------------------------------------ tick
    def step(self, now_s: float) -> list[can.Message]:
        """Run one control tick at ``now_s``; return the frames to send (reused objects)."""
        if self.stage_ns is not None:
            return self._step_timed(now_s, self.stage_ns)
        dt = self._advance_clock(now_s)
        pack_fault = self._update_battery(now_s, dt)
        self._update_motors(now_s, dt)
        out = self._compute_limits(now_s, dt, pack_fault)
        return self._publish(now_s, out)

    def _step_timed(self, now_s: float, stages: list[int]) -> list[can.Message]:
        """:meth:`step` with ``perf_counter_ns`` taken around its phases (see ``stage_ns``)."""
        stages[0] = perf_counter_ns()
        dt = self._advance_clock(now_s)
        pack_fault = self._update_battery(now_s, dt)
        stages[1] = perf_counter_ns()
        self._update_motors(now_s, dt)
        stages[2] = perf_counter_ns()
        out = self._compute_limits(now_s, dt, pack_fault)
        stages[3] = perf_counter_ns()
        frames = self._publish(now_s, out)
        stages[4] = perf_counter_ns()
        return frames

    def _advance_clock(self, now_s: float) -> float:
        """The time step [s] since the last tick, snapped to the period grid (0 after a
        duplicated tick time or a backward jump)."""
        period = self._period_s
        dt = period if self._last_step_s is None else now_s - self._last_step_s
        if dt < 0.0:
            # The clock jumped backwards (only a simulated or replayed clock can): keep every
            # message's age as it was, so nothing stale looks fresh; no integration this tick.
            self.signal_map.shift_stamps(dt)
            self.counters.clock_jumps += 1
            dt = 0.0
        elif dt == 0.0:
            pass  # a duplicated tick time: no integration, limits still computed
        else:
            # Ticks run on a grid: snap dt to a whole number of periods, so the result does not
            # depend on the clock's absolute value (float rounding at t = 10^3 s vs 0 s).
            n = round(dt / period)
            if n >= 1 and abs(dt - n * period) < 1e-6:
                dt = n * period
            self._elapsed_periods += max(1, n)
        self._last_step_s = now_s
        self.counters.ticks += 1
        return dt

    def _update_battery(self, now_s: float, dt_s: float) -> Reason:
        """Pack input health, the EKF update and the cross-checks; fill :attr:`pack_inputs`.
        Returns the pack fault (``Reason.NONE``: healthy)."""
        values = self.snapshot.values
        pack_fault = self._group_fault(self._pack_messages, now_s)
        voltage = values[self._i_voltage]
        voltage_valid = pack_fault is Reason.NONE and voltage >= self._voltage_valid_min_v
        current = values[self._i_current]
        # Unmapped cell temperatures: the model's own temperature stands in (25 °C until known).
        t_max = values[self._i_tmax] if self._i_tmax >= 0 else self.battery.temp_c
        t_min = values[self._i_tmin] if self._i_tmin >= 0 else t_max
        if (pack_fault is Reason.NONE or self.battery.ready) and not self._update_ekf(
            now_s, pack_fault, current, voltage, voltage_valid, 0.5 * (t_max + t_min), dt_s
        ):
            pack_fault = Reason.CONTROLLER_FAULT
        if pack_fault is Reason.NONE and self._cross_check_failed(
            now_s, current, voltage, voltage_valid
        ):
            pack_fault = Reason.IMPLAUSIBLE_INPUT
            self.counters.implausible_ticks += 1
        self._pack_power_w = current * voltage if voltage_valid else 0.0
        self._fill_pack_inputs(pack_fault, voltage_valid, t_max, t_min)
        return pack_fault

    def _update_ekf(
        self,
        now_s: float,
        pack_fault: Reason,
        current_a: float,
        voltage_v: float,
        voltage_valid: bool,
        temp_c: float,
        dt_s: float,
    ) -> bool:
        """One EKF update on the measured current, or on its stand-in while the BMS's current
        is stale (with the covariance widened for the stand-in's bias). False: it failed."""
        current_sigma_a = 0.0
        model_current = current_a
        if pack_fault is not Reason.NONE and not (
            now_s - self.snapshot.stamps_s[self._i_current] <= self._current_timeout_s
            and current_a == current_a
        ):
            model_current, current_sigma_a = self._fallback_current_a(now_s)
        try:
            self.battery.update(model_current, voltage_v, voltage_valid, temp_c, dt_s)
            if current_sigma_a > 0.0:
                self.battery.widen_for_current_bias(current_sigma_a, dt_s)
        except (ValueError, ZeroDivisionError, OverflowError):
            self.counters.estimator_errors += 1
            return False
        return True

    def _fill_pack_inputs(
        self, pack_fault: Reason, voltage_valid: bool, t_max: float, t_min: float
    ) -> None:
        """The limit calculator's pack inputs: health, EKF state, temperatures, BMS limits."""
        values = self.snapshot.values
        pack = self.pack_inputs
        pack.fault = pack_fault
        if not voltage_valid:
            pack.degraded = Reason.VOLTAGE_NOT_VALID
        elif self.output_stalled:
            pack.degraded = Reason.TX_STALLED
        else:
            pack.degraded = Reason.NONE
        ekf = self.battery.ekf
        if ekf is not None:
            x = ekf.x  # [soc, v_rc_1, ...]
            pack.soc = x[0]
            pack.soc_sigma = ekf.soc_sigma
            vr = pack.v_rc_v
            for k in range(len(vr)):
                vr[k] = x[k + 1]
            pack.surface_soc_drop = ekf.surface_soc_drop
        else:
            pack.soc = math.nan
        pack.model_temp_c = self.battery.temp_c
        pack.cell_temp_max_c = t_max
        pack.cell_temp_min_c = t_min
        pack.bms_discharge_limit_a = values[self._i_dcl] if self._i_dcl >= 0 else math.nan
        pack.bms_charge_limit_a = values[self._i_ccl] if self._i_ccl >= 0 else math.nan

    def _update_motors(self, now_s: float, dt_s: float) -> None:
        """Each motor's input health and thermal network step."""
        values = self.snapshot.values
        pair = self._motor_pair
        if pair is not None and dt_s == self._period_s:
            # Two copper-only networks, one period: both stepped by one generated call.
            a, b = self.motors
            fault_a = self._group_fault(self._motor_messages[0], now_s)
            fault_b = self._group_fault(self._motor_messages[1], now_s)
            a.read_inputs(values, fault_a is Reason.NONE)
            b.read_inputs(values, fault_b is Reason.NONE)
            pair.step(a.i_rms_a, a.coolant_temp_c, b.i_rms_a, b.coolant_temp_c)
            a.compare_sensor(values)
            b.compare_sensor(values)
            self.motor_inputs[0].fault = fault_a
            self.motor_inputs[1].fault = fault_b
        else:
            for k, motor in enumerate(self.motors):
                fault = self._group_fault(self._motor_messages[k], now_s)
                motor.update(values, dt_s, fault is Reason.NONE)
                self.motor_inputs[k].fault = fault

    def _compute_limits(self, now_s: float, dt_s: float, pack_fault: Reason) -> LimitOutput:
        """The range estimate and the limits; decides whether this is an estimator-rate tick."""
        # The estimator-rate work runs every N periods of elapsed time (counted on the grid).
        self._slow_tick = self._elapsed_periods >= self._next_slow_periods
        pack = self.pack_inputs
        if self.battery.ready and pack_fault is Reason.NONE and dt_s > 0.0:
            self.range.update(
                dt_s,
                self._pack_power_w,
                self._speed_mps(now_s),
                pack.soc,
                self.settings.battery.soc_min_fraction,
                self._pack_energy_wh,
            )
        return self.calculator.compute(pack, self.motor_inputs, dt_s, self._slow_tick)

    def _publish(self, now_s: float, out: LimitOutput) -> list[can.Message]:
        """Count the status and encode the output frames (the estimator frames on slow ticks)."""
        self.last_output = out
        if out.status is Status.FAULT:
            self.counters.faults += 1
        elif out.status is Status.DEGRADED:
            self.counters.degraded += 1
        frames = self._encode(now_s, out)
        if self._slow_tick:
            # After a stall: back onto the grid, no burst of estimator frames.
            self._next_slow_periods = self._elapsed_periods + self._slow_every
            frames = frames + self._encode_slow(now_s)
        return frames

    def _cross_check_failed(
        self, now_s: float, current_a: float, voltage_v: float, voltage_valid: bool
    ) -> bool:
        """Redundant measurements disagree for longer than ``plausibility.persist_s``.

        Pack current vs the sum of the inverters' DC currents; pack voltage vs each inverter's
        DC-link voltage; pack voltage vs Ns × the BMS's mean cell voltage. Each check needs all
        its inputs fresh (a stale input is already a fault of its own).
        """
        values = self.snapshot.values
        stamps = self.snapshot.stamps_s
        fresh = self._fresh_window_s
        bad = False
        if self._current_mismatch_a > 0.0 and self._i_dc_check:
            total = 0.0
            for i in self._i_dc_check:
                if not now_s - stamps[i] < fresh:
                    break
                total += values[i]
            else:
                bad = abs(current_a - total) > self._current_mismatch_a
        if not bad and voltage_valid and self._voltage_mismatch_v > 0.0:
            v_min = self._voltage_valid_min_v
            for i in self._i_dc_link:
                v = values[i]
                if (
                    now_s - stamps[i] < fresh
                    and v >= v_min
                    and abs(v - voltage_v) > self._voltage_mismatch_v
                ):
                    bad = True
                    break
        if not bad and voltage_valid and self._cell_sum_mismatch_v > 0.0:
            lo, hi = self._i_cell_lo, self._i_cell_hi
            if lo >= 0 and hi >= 0 and now_s - stamps[lo] < fresh and now_s - stamps[hi] < fresh:
                v_cells = 0.5 * (values[lo] + values[hi]) * self._n_series
                bad = abs(v_cells - voltage_v) > self._cell_sum_mismatch_v
        if not bad:
            self._mismatch_since_s = math.nan
            return False
        if self._mismatch_since_s != self._mismatch_since_s:
            self._mismatch_since_s = now_s
        return now_s - self._mismatch_since_s >= self._mismatch_persist_s

    def _fallback_current_a(self, now_s: float) -> tuple[float, float]:
        """(pack current [A], its bias bound [A]) while the BMS's own current is stale: the sum
        of the inverters' DC currents when every one is fresh (by its own message's timeout),
        known to within ``plausibility.current_mismatch_a`` (auxiliary loads, sensor error; the
        pack maximum when that check is off); else 0 A, known only to within the pack's hardware
        discharge maximum."""
        stamps = self.snapshot.stamps_s
        values = self.snapshot.values
        total = 0.0
        for i, timeout_s in self._dc_inputs:
            v = values[i]
            if not (now_s - stamps[i] <= timeout_s and v == v):
                return 0.0, self._unknown_current_sigma_a
            total += v
        if not self._dc_inputs:
            return 0.0, self._unknown_current_sigma_a
        return total, self._inverter_sum_sigma_a

    def _speed_mps(self, now_s: float) -> float:
        """Vehicle speed [m/s]: the sensor node when fresh, else the motors' mean wheel speed."""
        values = self.snapshot.values
        stamps = self.snapshot.stamps_s
        i = self._i_speed
        if i >= 0 and now_s - stamps[i] < 1.0:
            return values[i]
        total, n = 0.0, 0
        for j in self._i_rpm:
            if j >= 0 and now_s - stamps[j] < 1.0:
                total += values[j]
                n += 1
        return abs(total / n) * self._mps_per_rpm if n else 0.0

    def _encode(self, now_s: float, out: LimitOutput) -> list[can.Message]:
        n_m = len(self.motors)
        values = self.snapshot.values
        if self._split_equal or n_m == 0:
            for k in range(n_m):
                self._inv_dc[k] = out.discharge_current_a / n_m
                self._inv_dcb[k] = out.charge_current_a / n_m
        else:
            demand = [
                max(values[i], 0.0) if i >= 0 and values[i] == values[i] else 0.0
                for i in self._i_dc_inv
            ]
            total = sum(demand)
            for k in range(n_m):
                share = demand[k] / total if total > 1.0 else 1.0 / n_m
                self._inv_dc[k] = out.discharge_current_a * share
                self._inv_dcb[k] = out.charge_current_a / n_m
        for k, motor in enumerate(self.motors):
            self._inv_ac[k] = motor.rms_to_peak(out.motor_current_a[k])
            self._motor_reason_int[k] = int(out.motor_reason[k])
        reason = out.discharge_reason
        return self.outputs.encode_limits(
            now_s,
            out.discharge_current_a,
            out.charge_current_a,
            out.discharge_power_kw,
            out.charge_power_kw,
            int(reason),
            int(out.status),
            out.motor_current_a,
            self._motor_reason_int,
            self._inv_dc,
            self._inv_dcb,
            self._inv_ac,
        )

    def _encode_slow(self, now_s: float) -> list[can.Message]:
        b = self.battery
        for k, motor in enumerate(self.motors):
            self._winding[k] = motor.hottest_temp_c
            self._margin[k] = self.settings.motor.t_max_c - motor.hottest_temp_c
        health = 0 if b.ready and all(m.healthy for m in self.motors) else (1 if b.ready else 2)
        r = self.range
        return self.outputs.encode_slow(
            now_s,
            b.soc * 100.0,
            b.soc_sigma * 100.0,
            b.pack_ocv_v,
            health,
            self._winding,
            self._margin,
            r.sustainable_power_w / 1000.0,
            r.usable_energy_wh / 1000.0,
            r.remaining_range_km,
            r.remaining_laps,
            r.energy_per_distance_wh_per_km,
        )

    def shutdown_frames(self, now_s: float) -> list[can.Message]:
        """The last frames before exit: zero limits, ``Status = FAULT``, reason SHUTDOWN."""
        n_m = len(self.motors)
        zeros = [0.0] * n_m
        self.outputs.force_commands()
        return list(
            self.outputs.encode_limits(
                now_s,
                0.0,
                0.0,
                0.0,
                0.0,
                int(Reason.SHUTDOWN),
                int(Status.FAULT),
                zeros,
                [int(Reason.SHUTDOWN)] * n_m,
                zeros,
                zeros,
                zeros,
            )
        )
