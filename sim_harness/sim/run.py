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


def run_closed_loop(settings: Settings, sim: SimSettings, out_dir: Path | None,
                    seed: int | None = None, duration_s: float | None = None,
                    laps: int | None = None, progress: bool = True,
                    csv_every_n_ticks: int | None = None, stage_times: bool = False,
                    telemetry_port: int | None = None) -> RunResult:
    """Run the scenario; write ``can.log`` into ``out_dir`` (None: no files). See module doc.

    ``stage_times``: also time every stage of the loop in CPU time (slower;
    :mod:`sim_harness.sim.stage_times`) into the summary's ``tick_stage_cpu_us``.
    With ``settings.telemetry.enabled`` (``sim endurance --telemetry``) the controller's state is
    published for ``powerctl monitor`` at ``telemetry.rate_hz`` of WALL time (the simulation
    runs faster than real time; a monitor wants the newest state, not every tick's).
    """
    seed = sim.seed if seed is None else seed
    db = load_settings_dbc(settings)
    controller = Controller(settings, db)
    plant = Plant(settings, db, sim, seed, laps)
    sensors = SensorFrames(settings, db, sim.sensors, seed + 1)
    decoder = LimitDecoder(settings, db)
    lim = decoder.limits
    period = settings.loop.period_s
    every = csv_every_n_ticks or sim.output.csv_every_n_ticks
    t0 = 0.0
    max_t = min(sim.scenario.max_duration_s, duration_s if duration_s is not None else math.inf)
    n_ticks_max = math.floor(max_t / period + 1e-9)
    logger = None
    log_path = None
    if out_dir is not None and sim.output.can_log:
        out_dir.mkdir(parents=True, exist_ok=True)
        log_path = out_dir / "can.log"
        # the project's candump writer: same bytes as python-can's CanutilsLogWriter, faster
        logger = CandumpWriter(log_path, channel=settings.bus.channel)
    # the frames of a tick in order: the plant's (received), then the controller's (sent)
    log_in = logger.write_frames if logger is not None else None
    log_out = logger.write_messages if logger is not None else None
    ingest, step = controller.signal_map.ingest, controller.step
    perf = time.perf_counter
    tick_us = array("d")
    rows: list[tuple[float, ...]] = []
    cut_record = CutRecord()
    note_cut = cut_record.note
    # compliance excess (max over the run of current/power minus the published limit)
    ex_dis_a = ex_chg_a = ex_dis_kw = ex_motor_a = -math.inf
    max_wind = max_cell = max_hot = max_coolant = -math.inf
    min_soc = min_group_soc = math.inf
    n_motors = plant.n
    progress_bar = _Progress(plant.driver.planned_laps, progress,
                    max_t if math.isfinite(max_t) and duration_s is not None else None)
    pt = plant.powertrain
    motors = plant.motors
    winding = plant.winding_temp_c
    pack = plant.pack
    view = plant.view
    build_raw = sensors.build_raw
    div_slow = sensors.div_slow
    advance = plant.advance
    update_limits = decoder.update
    refresh_bms = plant.refresh_bms
    driver = plant.driver
    timer = StageTimer() if stage_times else None
    if timer is not None:
        refresh_bms = timer.wrap("bms_refresh", refresh_bms)
        build_raw = timer.wrap("sensor_frames", build_raw)
        ingest = timer.wrap("controller_receive", ingest)
        step = timer.wrap("controller_step", step)
        log_in = timer.wrap("can_log", log_in) if log_in is not None else None
        log_out = timer.wrap("can_log", log_out) if log_out is not None else None
        update_limits = timer.wrap("limit_decode", update_limits)
        advance = timer.wrap("plant_advance", advance)
    i_rms = pt.i_rms_a
    cuts = pt.cut
    tele = _wall_paced_publisher(settings, controller, telemetry_port)
    tele_every_s = 1.0 / settings.telemetry.rate_hz
    tele_next = 0.0
    started = perf()
    cpu_started = time.process_time()
    k = 0
    interrupted = False
    try:
        while k <= n_ticks_max:
            t = t0 + k * period
            if k % div_slow == 0:
                refresh_bms()
            frames = build_raw(k, view)
            for arb, ext, data in frames:
                ingest(arb, ext, data, t)
            if log_in is not None:
                log_in(t, frames)
            c0 = perf()
            out = step(t)
            tick_us.append((perf() - c0) * 1e6)
            if log_out is not None:
                log_out(out)
            update_limits(out)
            if tele is not None and perf() >= tele_next:
                tele.offer(t)
                tele_next = perf() + tele_every_s
            if driver.phase is FINISHED or k == n_ticks_max:  # plant.finished
                break
            lo = controller.last_output
            charge_reason = int(lo.charge_reason) if lo is not None else int(Reason.NONE)
            advance(period, lim, charge_reason)
            # compliance of the interval just simulated with the limits published at t_k
            # (comparisons, not max()/min(): the same results, the first value wins ties)
            i = pt.pack_current_a
            x = i - lim.discharge_a
            if x > ex_dis_a:
                ex_dis_a = x
            x = -i - lim.charge_a
            if x > ex_chg_a:
                ex_chg_a = x
            x = i * pack.voltage_v / 1000.0 - lim.discharge_w / 1000.0
            if x > ex_dis_kw:
                ex_dis_kw = x
            for m in range(n_motors):
                x = i_rms[m] - lim.motor_rms_a[m]
                if x > ex_motor_a:
                    ex_motor_a = x
            cut = cuts[0] if cuts[0] != CUT_NONE else cuts[-1]
            if cut != cut_record.last:
                note_cut(k, cut)
            x = pack.soc
            if x < min_soc:
                min_soc = x
            x = pack.group_soc_min
            if x < min_group_soc:
                min_group_soc = x
            for x in winding:
                if x > max_wind:
                    max_wind = x
            for mm in motors:
                x = mm.hottest_temp_c
                if x > max_hot:
                    max_hot = x
            x = pack.cell_t_max
            if x > max_cell:
                max_cell = x
            x = plant.coolant_c
            if x > max_coolant:
                max_coolant = x
            if k % every == 0:
                rows.append(_row(plant, controller, lim, t + period, cut))
            k += 1
            if k % 500 == 0:
                progress_bar.update(plant.driver.laps_done, plant.t_s, perf() - started)
    except KeyboardInterrupt:
        interrupted = True  # Ctrl-C: the summary of what was simulated, marked partial
    finally:
        if logger is not None:
            logger.stop()
        if tele is not None:
            tele.stop()
    excess = {"discharge_a": ex_dis_a, "charge_a": ex_chg_a, "discharge_kw": ex_dis_kw,
              "motor_rms_a": ex_motor_a}
    wall = perf() - started
    cpu = time.process_time() - cpu_started
    progress_bar.update(plant.driver.laps_done, plant.t_s, wall, force=True)
    progress_bar.close()
    sim_time = k * period
    spans = limited_spans(cut_record, k, period)
    summary = _summary(plant, controller, sim_time, wall, tick_us, time_limited_s(spans), excess,
                       min_soc, min_group_soc, max_wind, max_hot, max_cell, max_coolant, period,
                       seed, rows)
    # CPU time of this process: the speed on an unshared core (the wall clock counts the
    # time other processes held the CPU)
    summary["cpu_time_s"] = round(cpu, 2)
    if timer is not None:
        summary["tick_stage_cpu_us"] = timer.per_tick_us(k + 1, cpu)
    summary["sim_speed_x_cpu"] = round(sim_time / cpu, 1) if cpu > 0 else None
    # a run stopped by Ctrl-C: what it simulated, marked (its can.log ends where it stopped)
    summary["partial"] = interrupted
    return RunResult(summary=summary, rows=rows, can_log=log_path, limited=spans,
                     interrupted=interrupted)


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


def _summary(plant: Plant, controller: Controller, sim_time: float, wall: float,
             tick_us: array[float], limited: dict[str, float],
             excess: dict[str, float], min_soc: float, min_group_soc: float, max_wind: float,
             max_hot: float, max_cell: float, max_coolant: float, period: float,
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
        "min_soc_pct": r3(100.0 * min_soc),
        "min_group_soc_pct": r3(100.0 * min_group_soc),
        "final_soc_pct": r3(100.0 * plant.pack.soc),
        "final_ekf_soc_pct": r3(100.0 * controller.battery.ekf.soc)
        if controller.battery.ekf is not None else None,
        "max_winding_temp_c": r3(max_wind),
        "max_motor_node_temp_c": r3(max_hot),
        "max_cell_temp_c": r3(max_cell),
        "max_coolant_temp_c": r3(max_coolant),
        "time_limited_s": {k: r3(v) for k, v in sorted(limited.items())},
        "limit_excess": {k: r3(v) for k, v in excess.items()},
        "controller_faults": controller.counters.faults,
        "overruns": n_over,
        "controller_tick_us": {"mean": round(sum(tick_us) / max(1, len(tick_us)), 1),
                               "p99": round(_percentile(tick_us, 0.99), 1),
                               "max": round(max(tick_us, default=0.0), 1)},
        "wall_time_s": round(wall, 2),
        "sim_speed_x_realtime": round(sim_time / wall, 1) if wall > 0 else None,
    }
