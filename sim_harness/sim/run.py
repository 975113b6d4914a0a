"""Closed loop: plant and controller in lockstep in simulated time (deterministic for a seed).

Tick k runs at t_k = t0 + k·period (never accumulated): the plant's frames of tick k are stamped
t_k and received at t_k, then ``Controller.step(t_k)`` — the convention of
:func:`sim_harness.replay.engine.replay_stepped`, so replaying ``can.log`` gives the same output
frames. The plant then advances one period obeying the limits the controller just published
(so the current during (t_k, t_k+1] is bounded by the limits of tick k).
"""

from __future__ import annotations

import math
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.config.settings import Settings
from controller.limits.reasons import Reason
from controller.runtime.controller import Controller
from controller.runtime.dbc import load_settings_dbc
from sim_harness.progress import bar
from sim_harness.race_window import RaceAverages, race_averages, race_mask
from sim_harness.replay.candump import CandumpWriter
from sim_harness.sim.config import SimSettings
from sim_harness.sim.driver import FINISHED
from sim_harness.sim.limited import CutRecord, LimitedSpan, limited_spans, time_limited_s
from sim_harness.sim.plant import Plant
from sim_harness.sim.powertrain import CUT_NONE, LimitDecoder
from sim_harness.sim.sensors import SensorFrames
from sim_harness.sim.stage_times import StageTimer

#: Signal-table columns (SI units in the names; reason/status are the CAN codes).
COLUMNS: tuple[str, ...] = (
    "t_s", "lap", "distance_m", "speed_mps", "target_speed_mps", "torque_request_nm",
    "torque_rl_nm", "torque_rr_nm", "i_rms_rl_a", "i_rms_rr_a", "pack_current_a",
    "pack_voltage_v", "pack_power_kw", "soc_pct", "group_soc_min_pct", "ekf_soc_pct",
    "cell_temp_max_c", "cell_v_min_v", "cell_v_max_v", "winding_rl_c", "winding_rr_c",
    "est_winding_rl_c", "est_winding_rr_c", "coolant_c", "discharge_limit_a", "charge_limit_a",
    "discharge_limit_kw", "charge_limit_kw", "motor_limit_rl_a", "motor_limit_rr_a", "reason",
    "status", "motor_reason_rl", "motor_reason_rr", "bms_dcl_a", "brake_force_n", "cut",
)

_COL = {name: i for i, name in enumerate(COLUMNS)}

#: summary.json keys whose values depend on the wall clock (excluded from determinism checks).
WALL_CLOCK_KEYS: tuple[str, ...] = ("sim_speed_x_realtime", "wall_time_s", "overruns",
                                    "controller_tick_us", "output_write_s", "cpu_time_s",
                                    "sim_speed_x_cpu", "tick_stage_cpu_us")


@dataclass
class RunResult:
    """What a run produced: summary dict, the signal table rows, and file paths."""

    summary: dict[str, Any]
    rows: list[tuple[float, ...]] = field(default_factory=list)
    can_log: Path | None = None
    #: stopped by Ctrl-C before the end of the scenario
    interrupted: bool = False
    #: what cut the car's torque, span by span (the summary's time_limited_s sums these)
    limited: list[LimitedSpan] = field(default_factory=list)


class _Progress:
    """The run's progress bar (laps, or simulated seconds with a duration): the shared
    :func:`sim_harness.progress.bar`, on a terminal only."""

    def __init__(self, total_laps: int, enabled: bool, duration_s: float | None = None) -> None:
        self.total = max(1, total_laps)
        self.duration_s = duration_s
        self._bar = (bar(desc="sim endurance", total=duration_s or self.total,
                         unit=" s" if duration_s else " lap") if enabled else None)
        self._next = 0.0

    def update(self, laps: int, t_s: float, wall_s: float, force: bool = False) -> None:
        b = self._bar
        if b is None or b.disable or (wall_s < self._next and not force):
            return
        self._next = wall_s + 0.25
        b.n = min(t_s, self.duration_s) if self.duration_s else min(laps, self.total)
        speed = t_s / wall_s if wall_s > 0 else 0.0
        b.set_postfix_str(f"lap {laps}/{self.total}, t {t_s:.0f} s, {speed:.0f}x real time",
                          refresh=False)
        b.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _percentile(values: array[float], q: float) -> float:
    if not values:
        return 0.0
    s = sorted(values)
    return float(s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))])


@dataclass(frozen=True)
class RunOptions:
    """How a closed-loop run goes; None takes the scenario's own setting (``SimSettings``)."""

    seed: int | None = None
    #: simulated seconds at most (the scenario's ``max_duration_s`` bounds it too)
    duration_s: float | None = None
    laps: int | None = None
    progress: bool = True
    csv_every_n_ticks: int | None = None
    #: also time every stage of the loop in CPU time (slower; :mod:`sim_harness.sim.stage_times`)
    stage_times: bool = False
    telemetry_port: int | None = None


class _Extremes:
    """What the run reached: the plant's extremes and the compliance excess (the maximum over
    the run of current or power minus the limit published for that interval)."""

    def __init__(self) -> None:
        self.ex_dis_a = self.ex_chg_a = self.ex_dis_kw = self.ex_motor_a = -math.inf
        self.max_wind = self.max_cell = self.max_hot = self.max_coolant = -math.inf
        self.min_soc = self.min_group_soc = math.inf

    def note(self, plant: Plant, lim: Any) -> None:
        """Fold in the interval just simulated (comparisons, not max()/min(): the same results,
        the first value wins ties)."""
        self._note_excess(plant, lim)
        self._note_extremes(plant)

    def _note_excess(self, plant: Plant, lim: Any) -> None:
        pt, pack = plant.powertrain, plant.pack
        i = pt.pack_current_a
        x = i - lim.discharge_a
        if x > self.ex_dis_a:
            self.ex_dis_a = x
        x = -i - lim.charge_a
        if x > self.ex_chg_a:
            self.ex_chg_a = x
        x = i * pack.voltage_v / 1000.0 - lim.discharge_w / 1000.0
        if x > self.ex_dis_kw:
            self.ex_dis_kw = x
        i_rms, limit_rms = pt.i_rms_a, lim.motor_rms_a
        for m in range(plant.n):
            x = i_rms[m] - limit_rms[m]
            if x > self.ex_motor_a:
                self.ex_motor_a = x

    def _note_extremes(self, plant: Plant) -> None:
        pack = plant.pack
        x = pack.soc
        if x < self.min_soc:
            self.min_soc = x
        x = pack.group_soc_min
        if x < self.min_group_soc:
            self.min_group_soc = x
        for x in plant.winding_temp_c:
            if x > self.max_wind:
                self.max_wind = x
        for mm in plant.motors:
            x = mm.hottest_temp_c
            if x > self.max_hot:
                self.max_hot = x
        x = pack.cell_t_max
        if x > self.max_cell:
            self.max_cell = x
        x = plant.coolant_c
        if x > self.max_coolant:
            self.max_coolant = x

    def excess(self) -> dict[str, float]:
        """The compliance excess by quantity [A, kW]."""
        return {"discharge_a": self.ex_dis_a, "charge_a": self.ex_chg_a,
                "discharge_kw": self.ex_dis_kw, "motor_rms_a": self.ex_motor_a}


class ClosedLoop:
    """One closed-loop run (see the module doc): set up by the constructor, advanced by
    :meth:`tick`, reported by :meth:`result`; :meth:`run` does all three.

    With ``settings.telemetry.enabled`` (``sim endurance --telemetry``) the controller's state is
    published for ``powerctl monitor`` at ``telemetry.rate_hz`` of WALL time (the simulation
    runs faster than real time; a monitor wants the newest state, not every tick's).
    """

    def __init__(self, settings: Settings, sim: SimSettings, out_dir: Path | None,
                 options: RunOptions | None = None) -> None:
        """Build plant, sensors, controller and decoder; open ``out_dir``/can.log (None: no
        files)."""
        opt = options or RunOptions()
        self.seed = sim.seed if opt.seed is None else opt.seed
        db = load_settings_dbc(settings)
        self.controller = Controller(settings, db)
        self.plant = Plant(settings, db, sim, self.seed, opt.laps)
        self.sensors = SensorFrames(settings, db, sim.sensors, self.seed + 1)
        self.decoder = LimitDecoder(settings, db)
        self.period_s = settings.loop.period_s
        self.csv_every = opt.csv_every_n_ticks or sim.output.csv_every_n_ticks
        max_t = min(sim.scenario.max_duration_s,
                    opt.duration_s if opt.duration_s is not None else math.inf)
        #: index of the last tick (the run ends there at the latest)
        self.last_tick = math.floor(max_t / self.period_s + 1e-9)
        self.progress = _Progress(self.plant.driver.planned_laps, opt.progress,
                                  max_t if math.isfinite(max_t) and opt.duration_s is not None
                                  else None)
        self.can_log, self._logger = _open_can_log(settings, sim, out_dir)
        self.timer = StageTimer() if opt.stage_times else None
        self._bind_stages()
        self._tele = _wall_paced_publisher(settings, self.controller, opt.telemetry_port)
        self._tele_every_s = 1.0 / settings.telemetry.rate_hz
        self._tele_next = 0.0
        self.tick_us = array("d")
        self.rows: list[tuple[float, ...]] = []
        self.cuts = CutRecord()
        self.extremes = _Extremes()

    def _bind_stages(self) -> None:
        """The loop's stage callables, each wrapped by the stage timer when there is one."""
        logger, plant = self._logger, self.plant
        # the frames of a tick in order: the plant's (received), then the controller's (sent)
        stages: dict[str, Any] = {
            "bms_refresh": plant.refresh_bms,
            "sensor_frames": self.sensors.build_raw,
            "controller_receive": self.controller.signal_map.ingest,
            "controller_step": self.controller.step,
            "log_in": logger.write_frames if logger is not None else None,
            "log_out": logger.write_messages if logger is not None else None,
            "limit_decode": self.decoder.update,
            "plant_advance": plant.advance,
        }
        timer = self.timer
        if timer is not None:
            for name, fn in stages.items():
                if fn is not None:
                    stages[name] = timer.wrap("can_log" if name.startswith("log_") else name, fn)
        self._refresh_bms = stages["bms_refresh"]
        self._build_raw = stages["sensor_frames"]
        self._ingest = stages["controller_receive"]
        self._step = stages["controller_step"]
        self._log_in = stages["log_in"]
        self._log_out = stages["log_out"]
        self._update_limits = stages["limit_decode"]
        self._advance = stages["plant_advance"]

    def tick(self, k: int) -> bool:
        """Tick ``k`` at t_k = k·period: the plant's frames in, the controller's step, its limits
        decoded, then the plant advanced one period under them. False: the run ends at ``k``
        (the scenario finished or ``k`` is the last tick; the plant is not advanced)."""
        t = k * self.period_s
        if k % self.sensors.div_slow == 0:
            self._refresh_bms()
        frames = self._build_raw(k, self.plant.view)
        ingest = self._ingest
        for arb, ext, data in frames:
            ingest(arb, ext, data, t)
        if self._log_in is not None:
            self._log_in(t, frames)
        perf = time.perf_counter
        c0 = perf()
        out = self._step(t)
        self.tick_us.append((perf() - c0) * 1e6)
        if self._log_out is not None:
            self._log_out(out)
        self._update_limits(out)
        if self._tele is not None and perf() >= self._tele_next:
            self._tele.offer(t)
            self._tele_next = perf() + self._tele_every_s
        if self.plant.driver.phase is FINISHED or k == self.last_tick:  # plant.finished
            return False
        self._advance_plant(k, t)
        return True

    def _advance_plant(self, k: int, t: float) -> None:
        """The plant's period under the limits just published, and what it reached."""
        plant, lim = self.plant, self.decoder.limits
        lo = self.controller.last_output
        charge_reason = int(lo.charge_reason) if lo is not None else int(Reason.NONE)
        self._advance(self.period_s, lim, charge_reason)
        self.extremes.note(plant, lim)
        cuts = plant.powertrain.cut
        cut = cuts[0] if cuts[0] != CUT_NONE else cuts[-1]
        if cut != self.cuts.last:
            self.cuts.note(k, cut)
        if k % self.csv_every == 0:
            self.rows.append(_row(plant, self.controller, lim, t + self.period_s, cut))

    def run(self) -> RunResult:
        """Tick until the scenario finishes, the duration is reached or Ctrl-C; the result."""
        perf = time.perf_counter
        started = perf()
        cpu_started = time.process_time()
        k = 0
        interrupted = False
        plant = self.plant
        try:
            while k <= self.last_tick:
                if not self.tick(k):
                    break
                k += 1
                if k % 500 == 0:
                    self.progress.update(plant.driver.laps_done, plant.t_s, perf() - started)
        except KeyboardInterrupt:
            interrupted = True  # Ctrl-C: the summary of what was simulated, marked partial
        finally:
            self.close()
        wall = perf() - started
        cpu = time.process_time() - cpu_started
        self.progress.update(plant.driver.laps_done, plant.t_s, wall, force=True)
        self.progress.close()
        return self.result(k, wall, cpu, interrupted)

    def close(self) -> None:
        """Stop the CAN log writer and the telemetry publisher."""
        if self._logger is not None:
            self._logger.stop()
        if self._tele is not None:
            self._tele.stop()

    def result(self, last_tick: int, wall_s: float, cpu_s: float,
               interrupted: bool) -> RunResult:
        """The summary of ticks 0 … ``last_tick`` (``wall_s``, ``cpu_s``: what they took)."""
        sim_time = last_tick * self.period_s
        spans = limited_spans(self.cuts, last_tick, self.period_s)
        summary = _summary(self.plant, self.controller, self.extremes, sim_time, wall_s,
                           self.tick_us, time_limited_s(spans), self.period_s, self.seed,
                           self.rows)
        # CPU time of this process: the speed on an unshared core (the wall clock counts the
        # time other processes held the CPU)
        summary["cpu_time_s"] = round(cpu_s, 2)
        if self.timer is not None:
            summary["tick_stage_cpu_us"] = self.timer.per_tick_us(last_tick + 1, cpu_s)
        summary["sim_speed_x_cpu"] = round(sim_time / cpu_s, 1) if cpu_s > 0 else None
        # a run stopped by Ctrl-C: what it simulated, marked (its can.log ends where it stopped)
        summary["partial"] = interrupted
        return RunResult(summary=summary, rows=self.rows, can_log=self.can_log, limited=spans,
                         interrupted=interrupted)


def run_closed_loop(settings: Settings, sim: SimSettings, out_dir: Path | None,
                    options: RunOptions | None = None) -> RunResult:
    """Run the scenario; write ``can.log`` into ``out_dir`` (None: no files). See module doc
    and :class:`ClosedLoop`."""
    return ClosedLoop(settings, sim, out_dir, options).run()


def _open_can_log(settings: Settings, sim: SimSettings,
                  out_dir: Path | None) -> tuple[Path | None, CandumpWriter | None]:
    """``out_dir``/can.log and its writer, or (None, None) without files."""
    if out_dir is None or not sim.output.can_log:
        return None, None
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "can.log"
    # the project's candump writer: same bytes as python-can's CanutilsLogWriter, faster
    return path, CandumpWriter(path, channel=settings.bus.channel)


def _wall_paced_publisher(settings: Settings, controller: Controller,
                          port: int | None) -> Any:
    """A started TelemetryPublisher that enqueues on every ``offer`` (the loop paces the calls
    in wall time), or None when telemetry is off."""
    if not settings.telemetry.enabled:
        return None
    import dataclasses

    from controller.telemetry.publisher import TelemetryPublisher

    every_tick = dataclasses.replace(settings.telemetry, rate_hz=1.0 / settings.loop.period_s)
    pub = TelemetryPublisher(every_tick, settings.vehicle.name, settings.loop.period_s,
                             base_dir=settings.base_dir, port=port)
    pub.attach(controller)
    pub.start()
    return pub


def _row(plant: Plant, controller: Controller, lim: Any, t: float, cut: int) -> tuple[float, ...]:
    pt, pack, m = plant.powertrain, plant.pack, plant.motors
    ekf = controller.battery.ekf
    est = controller.motors
    i = pt.pack_current_a
    return (
        t, float(plant.driver.laps_done), plant.distance_m, plant.speed_mps,
        plant.driver.target_mps, plant.torque_request_nm, pt.torque_nm[0], pt.torque_nm[-1],
        pt.i_rms_a[0], pt.i_rms_a[-1], i, pack.voltage_v, i * pack.voltage_v / 1000.0,
        100.0 * pack.soc, 100.0 * pack.group_soc_min,
        100.0 * ekf.soc if ekf is not None else math.nan, pack.cell_t_max, pack.cell_v_min,
        pack.cell_v_max, m[0].winding_temp_c, m[-1].winding_temp_c,
        est[0].hottest_temp_c, est[-1].hottest_temp_c, plant.coolant_c,
        lim.discharge_a, lim.charge_a, lim.discharge_w / 1000.0, lim.charge_w / 1000.0,
        lim.motor_rms_a[0], lim.motor_rms_a[-1], float(lim.reason), float(lim.status),
        float(lim.motor_reason[0]), float(lim.motor_reason[-1]), plant.bms_dcl_a,
        plant.brake_force_n, float(cut),
    )


def _race_averages(rows: list[tuple[float, ...]], check_laps: int,
                   race_laps: int) -> RaceAverages:
    """Average battery power and speed of the signal table over its race window."""
    import numpy as np

    if len(rows) < 2:
        return RaceAverages(0.0, 0.0, 0.0, 0.0)
    a = np.asarray(rows, dtype=float)
    t, v = a[:, _COL["t_s"]], a[:, _COL["speed_mps"]]
    mask = race_mask(t, v, a[:, _COL["lap"]], check_laps, race_laps)
    return race_averages(t, v, 1000.0 * a[:, _COL["pack_power_kw"]], mask)


def _summary(plant: Plant, controller: Controller, ext: _Extremes, sim_time: float,
             wall: float, tick_us: array[float], limited: dict[str, float], period: float,
             seed: int, rows: list[tuple[float, ...]]) -> dict[str, Any]:
    d = plant.driver
    crossings = plant.lap_crossings_s
    starts = [plant.sim.scenario.start_hold_s, *crossings][: len(crossings)]
    laps = [c - s for s, c in zip(starts, crossings, strict=True)]
    # the stop for the driver change is not lap time (FSAE scores it separately)
    for j in d.stops_after:
        if j < len(laps):
            laps[j] -= plant.sim.scenario.driver_change_s
    check = laps[: d.sc.check_laps]
    race = laps[d.sc.check_laps:]
    def r3(x: float) -> float | None:
        return round(float(x), 3) if math.isfinite(x) else None  # JSON has no inf
    n_over = sum(1 for x in tick_us if x > period * 1e6)
    distance_km = plant.distance_m / 1000.0
    energy_kwh = (plant.energy_out_j - plant.energy_in_j) / 3.6e6
    avg = _race_averages(rows, d.sc.check_laps, len(race))
    return {
        "seed": seed,
        "laps_completed": d.laps_done,
        "laps_planned": d.planned_laps,
        "finished": plant.finished,
        "total_time_s": r3(sim_time),
        "endurance_time_s": r3(sum(race)),
        "check_lap_times_s": [r3(x) for x in check],
        "lap_times_s": [r3(x) for x in race],
        "distance_km": r3(distance_km),
        "track_length_m": r3(plant.track.length_m),
        "energy_used_kwh": r3(energy_kwh),
        "energy_discharged_kwh": r3(plant.energy_out_j / 3.6e6),
        "energy_regenerated_kwh": r3(plant.energy_in_j / 3.6e6),
        # race_window.py's definition, shared with `powerctl margin` (race laps, driver change
        # and long standstills excluded), from the signal table it reads
        "average_battery_power_kw": r3(avg.battery_power_kw),
        "average_speed_kmh": r3(avg.speed_kmh),
        "race_window_time_s": r3(avg.race_time_s),
        "min_soc_pct": r3(100.0 * ext.min_soc),
        "min_group_soc_pct": r3(100.0 * ext.min_group_soc),
        "final_soc_pct": r3(100.0 * plant.pack.soc),
        "final_ekf_soc_pct": r3(100.0 * controller.battery.ekf.soc)
        if controller.battery.ekf is not None else None,
        "max_winding_temp_c": r3(ext.max_wind),
        "max_motor_node_temp_c": r3(ext.max_hot),
        "max_cell_temp_c": r3(ext.max_cell),
        "max_coolant_temp_c": r3(ext.max_coolant),
        "time_limited_s": {k: r3(v) for k, v in sorted(limited.items())},
        "limit_excess": {k: r3(v) for k, v in ext.excess().items()},
        "controller_faults": controller.counters.faults,
        "overruns": n_over,
        "controller_tick_us": {"mean": round(sum(tick_us) / max(1, len(tick_us)), 1),
                               "p99": round(_percentile(tick_us, 0.99), 1),
                               "max": round(max(tick_us, default=0.0), 1)},
        "wall_time_s": round(wall, 2),
        "sim_speed_x_realtime": round(sim_time / wall, 1) if wall > 0 else None,
    }
