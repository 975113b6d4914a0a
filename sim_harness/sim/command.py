"""``powerctl sim endurance --config F --out DIR [--sim-config F] [--seed N] [--duration S]
[--laps N]``: the closed-loop FSAE endurance of the ET-17 plant and the controller."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from controller.cli_contract import (
    InputFile,
    Interrupted,
    OutputDir,
    positive_float,
    positive_int,
)
from controller.commands import Command
from controller.errors import InputError
from controller.telemetry.switch import add_telemetry_arguments, telemetry_settings
from sim_harness.progress import add_quiet_option, set_quiet

REPO = Path(__file__).resolve().parents[2]
DEFAULT_SIM_CONFIG = REPO / "config" / "sim" / "et17_endurance.toml"
DEFAULT_CONFIG = REPO / "config" / "et17.toml"


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=str(DEFAULT_CONFIG),
                   type=InputFile(".toml", what="vehicle config"),
                   help="controller (vehicle) config file (TOML); default config/et17.toml")
    p.add_argument("--sim-config", default=str(DEFAULT_SIM_CONFIG),
                   type=InputFile(".toml", what="simulator config"),
                   help="plant/scenario config (TOML); default config/sim/et17_endurance.toml")
    p.add_argument("--out", required=True, type=OutputDir(what="output directory"),
                   help="output directory (created)")
    p.add_argument("--seed", type=int, help="random seed (default: the sim config's seed)")
    p.add_argument("--duration", type=positive_float,
                   help="stop after this much simulated time [s]")
    p.add_argument("--laps", type=positive_int,
                   help="stop after this many laps (system-check lap incl.)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    add_quiet_option(p, also="no summary print")
    p.add_argument("--stage-times", action="store_true",
                   help="also record the CPU time per loop stage (plant, frames, controller,"
                        " log) in summary.json's tick_stage_cpu_us (the run is slower)")
    add_telemetry_arguments(p)


def run_endurance(config: str | Path, sim_config: str | Path, out: str | Path,
                  seed: int | None = None, duration_s: float | None = None,
                  laps: int | None = None, plots: bool = True, progress: bool = True,
                  stage_times: bool = False, telemetry: bool = False,
                  telemetry_port: int | None = None) -> dict[str, Any]:
    """Run, write can.log, signals.csv, summary.json and plots into ``out``; return the summary."""
    import time

    from controller.config.loader import load_settings
    from sim_harness.sim.config import load_sim_settings
    from sim_harness.sim.outputs import write_plots, write_signals, write_summary
    from sim_harness.sim.run import RunOptions, run_closed_loop
    from sim_harness.sim.thermal_offset import thermal_offset_note

    if duration_s is not None and not duration_s > 0:
        raise InputError(f"--duration must be > 0 s, got {duration_s}")
    if laps is not None and laps < 1:
        raise InputError(f"--laps must be >= 1, got {laps}")
    settings, telemetry_port = telemetry_settings(load_settings(config), telemetry,
                                                  telemetry_port)
    sim = load_sim_settings(sim_config)
    if len(settings.motor.units) < 1:
        raise InputError(f"{config}: the simulator needs at least one [[motor.units]]")
    out_dir = Path(out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out_dir}: cannot create directory ({exc.strerror})") from None
    result = run_closed_loop(settings, sim, out_dir, RunOptions(
        seed=seed, duration_s=duration_s, laps=laps, progress=progress,
        stage_times=stage_times, telemetry_port=telemetry_port))
    t0 = time.perf_counter()
    write_signals(out_dir / "signals.csv", result.rows)
    plots = plots and sim.output.plots and not result.interrupted
    plot_paths = (write_plots(out_dir, result.rows, result.limited, thermal_offset_note(sim))
                  if plots else [])
    summary = dict(result.summary)
    summary["output_write_s"] = round(time.perf_counter() - t0, 2)
    summary["files"] = sorted(
        [p.name for p in plot_paths] + ["signals.csv", "summary.json"]
        + (["can.log"] if result.can_log is not None else []))
    write_summary(out_dir / "summary.json", summary)
    if result.interrupted:
        raise Interrupted(f"partial results ({summary['total_time_s']} s simulated, marked"
                          f" \"partial\": true) in {out_dir}: summary.json, signals.csv, can.log")
    return summary


def format_summary(summary: dict[str, Any]) -> list[str]:
    """A short human-readable report of a summary."""
    from sim_harness.race_window import RACE_WINDOW_TEXT

    def _f(x: Any, digits: int) -> str:
        return "-" if x is None else f"{x:.{digits}f}"

    laps = summary["lap_times_s"]
    s = summary
    lines = [
        f"laps {summary['laps_completed']}/{summary['laps_planned']}"
        f"  distance {_f(s['distance_km'], 2)} km  simulated {_f(s['total_time_s'], 1)} s"
        f"  (endurance time {_f(summary['endurance_time_s'], 1)} s, driver change excluded)",
        "lap times [s]: " + (", ".join(f"{x:.1f}" for x in laps) if laps else "-"),
        f"energy used {_f(summary['energy_used_kwh'], 3)} kWh"
        f" (regenerated {_f(summary['energy_regenerated_kwh'], 3)})",
        f"average battery power {_f(summary['average_battery_power_kw'], 2)} kW, average speed"
        f" {_f(summary['average_speed_kmh'], 2)} km/h {RACE_WINDOW_TEXT}"
        f" ({_f(summary.get('race_window_time_s'), 1)} s; as `powerctl margin` computes them)",
        f"SoC min {_f(s['min_soc_pct'], 2)} % (weakest group {_f(s['min_group_soc_pct'], 2)}"
        f" %), max winding {_f(summary['max_winding_temp_c'], 1)} °C,"
        f" max cell {_f(summary['max_cell_temp_c'], 1)} °C,"
        f" max coolant {_f(summary['max_coolant_temp_c'], 1)} °C",
        "time limited [s]: " + (", ".join(f"{k} {v:.1f}" for k, v in
                                          summary["time_limited_s"].items()) or "none"),
        f"limit excess (≤ 0 = obeyed): {summary['limit_excess']}",
        f"speed {summary['sim_speed_x_realtime']}x real time ({summary['wall_time_s']} s wall;"
        f" {summary['sim_speed_x_cpu']}x per CPU second, {summary['cpu_time_s']} s CPU),"
        f" controller tick {summary['controller_tick_us']['mean']} µs mean,"
        f" {summary['overruns']} ticks over the period",
    ]
    stages = summary.get("tick_stage_cpu_us")
    if stages:
        lines.append("CPU µs per tick: " + ", ".join(f"{k} {v}" for k, v in stages.items()))
    return lines


def _run(args: argparse.Namespace) -> int:
    set_quiet(args.quiet)
    summary = run_endurance(args.config, args.sim_config, args.out, args.seed, args.duration,
                            args.laps, plots=not args.no_plots, progress=not args.quiet,
                            stage_times=args.stage_times, telemetry=args.telemetry,
                            telemetry_port=args.telemetry_port)
    if not args.quiet:
        for line in format_summary(summary):
            print(line)
        print(f"outputs in {Path(args.out).resolve()}: {', '.join(summary['files'])}")
    return 0


ENDURANCE = Command(
    help="closed-loop FSAE endurance: ET-17 plant simulator + controller in simulated time",
    description=(
        "Run the plant simulator (vehicle, driver, motors/inverters obeying the published limits,"
        " truth battery/BMS, motor thermal truth, coolant loop, CAN frames) and the controller in"
        " lockstep over the endurance scenario; write can.log, signals.csv, summary.json and"
        " plots."
    ),
    add_arguments=_add_arguments,
    run=_run,
)
