"""A minimal software-in-the-loop rig: a steady plant, frames at realistic rates, and switches.

Drives a :class:`Controller` tick by tick in simulated time. Each source (BMS pack state, BMS
limits, BMS cell voltages, each inverter, the sensor node) can be silenced, and any frame can be
replaced or added, for staleness, malformed-frame and fault-injection tests. The pack voltage comes
from the controller's own cell model (PackModel), so the EKF sees a consistent plant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import can

from controller.battery.pack import PackConfiguration, PackModel
from controller.config.settings import Settings
from controller.limits.calculator import LimitOutput
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.frames import FrameFactory


@dataclass
class PlantState:
    """What the simulated vehicle reports (SI; current discharge +)."""

    pack_current_a: float = 20.0
    cell_temp_c: float = 25.0
    motor_phase_peak_a: float = 50.0
    motor_temp_c: float = 40.0
    coolant_temp_c: float = 30.0
    speed_mps: float = 10.0
    dc_link_voltage_override_v: float | None = None
    bms_dcl_a: float = 500.0
    bms_ccl_a: float = 200.0


@dataclass
class SourceSwitches:
    """Which frame sources are sending."""

    bms_pack: bool = True
    bms_limits: bool = True
    bms_cells: bool = True
    sensors: bool = True
    inverters: dict[str, bool] = field(default_factory=dict)


FrameFilter = Callable[[can.Message], list[can.Message]]


class SilRig:
    """Controller + plant + frame factory, stepped in simulated time."""

    def __init__(
        self, settings: Settings, initial_soc: float = 0.8, frame_filter: FrameFilter | None = None
    ) -> None:
        self.settings = settings
        db = load_settings_dbc(settings)
        self.controller = Controller(settings, db)
        self.ff = FrameFactory(settings, db)
        self.plant = PlantState()
        self.switches = SourceSwitches(inverters={u.inverter: True for u in settings.motor.units})
        self.pack = PackModel(
            self.controller.cell,
            PackConfiguration(settings.battery.n_series, settings.battery.n_parallel),
            initial_soc,
        )
        self.period_s = settings.loop.period_s
        self.t_s = 0.0
        self.k = 0
        self.frame_filter = frame_filter
        self.sent: list[list[can.Message]] = []
        self.extra_frames: list[can.Message] = []

    def plant_frames(self) -> list[can.Message]:
        """The frames the vehicle sends during the tick ending at ``t_s``."""
        p, sw, ff, t, k = self.plant, self.switches, self.ff, self.t_s, self.k
        v_cells = self.pack.terminal_voltage(p.pack_current_a, p.cell_temp_c)
        # The pack voltage is measured at the DC link (Quilici et al. 2026): 0 V when it is
        # de-energised, while the BMS still reads the cells.
        v_pack = v_cells if p.dc_link_voltage_override_v is None else p.dc_link_voltage_override_v
        frames: list[can.Message] = []
        if sw.bms_pack:
            frames.append(ff.bms_pack_state(t, p.pack_current_a, v_pack, 100 * self.pack.soc))
        if k % 10 == 0:
            if sw.bms_limits:
                frames.append(
                    ff.bms_limits(t, p.bms_dcl_a, p.bms_ccl_a, p.cell_temp_c + 1.0, p.cell_temp_c)
                )
            if sw.bms_cells:
                v_cell = v_cells / self.settings.battery.n_series
                frames.append(ff.bms_cell_voltages(t, v_cell - 0.005, v_cell + 0.005))
        for unit in self.settings.motor.units:
            if not sw.inverters.get(unit.inverter, True):
                continue
            frames.append(ff.inverter_speed(t, unit.inverter, 1000.0, v_pack))
            frames.append(
                ff.inverter_current(t, unit.inverter, p.motor_phase_peak_a, p.pack_current_a / 2)
            )
            if k % 10 == 0:
                frames.append(ff.inverter_temps(t, unit.inverter, p.motor_temp_c, 35.0))
        if sw.sensors and k % 5 == 0 and self.settings.motor.units:
            frames.append(
                ff.vehicle_sensors(t, p.coolant_temp_c, p.coolant_temp_c, 20.0, p.speed_mps)
            )
        if self.frame_filter is not None:
            frames = [f for frame in frames for f in self.frame_filter(frame)]
        frames += self.extra_frames
        self.extra_frames = []
        return frames

    def tick(self) -> LimitOutput:
        """One plant step, the frames, one controller tick; return the published limits."""
        for frame in self.plant_frames():
            self.controller.receive(frame, self.t_s)
        out_frames = self.controller.step(self.t_s)
        self.sent.append(
            [
                can.Message(
                    timestamp=m.timestamp,
                    arbitration_id=m.arbitration_id,
                    is_extended_id=m.is_extended_id,
                    data=bytes(m.data),
                )
                for m in out_frames
            ]
        )
        if len(self.sent) > 1000:
            del self.sent[:500]
        self.pack.step(self.plant.pack_current_a, self.plant.cell_temp_c, self.period_s)
        self.k += 1
        self.t_s += self.period_s
        out = self.controller.last_output
        assert out is not None
        return out

    def run(self, duration_s: float) -> list[tuple[float, float, float, int, int]]:
        """Tick for ``duration_s``; return (t, discharge A, charge A, reason, status) per tick."""
        rows = []
        for _ in range(round(duration_s / self.period_s)):
            t = self.t_s
            out = self.tick()
            rows.append(
                (
                    t,
                    out.discharge_current_a,
                    out.charge_current_a,
                    int(out.discharge_reason),
                    int(out.status),
                )
            )
        return rows
