"""The endurance margin study of Quilici et al. 2026 (their Table 4) on a simulator run or a
replayed log: powerctl margin --config config/et17.toml --log RUN [--vehicle F] [--json OUT]."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controller.cli_contract import InputFile, InputPath, OutputFile, write_text_atomic
from controller.commands import Command

REPO = Path(__file__).resolve().parents[2]
DEFAULT_VEHICLE = REPO / "config" / "vehicles" / "et17_vehicle.toml"


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, type=InputFile(".toml", what="controller config"),
                   help="controller config (TOML), e.g. config/et17.toml")
    p.add_argument("--log", required=True,
                   type=InputPath(what="endurance record"),
                   help="endurance record: a `powerctl sim endurance --out DIR` directory or the "
                        "signal CSV of `powerctl replay LOG --config F --signals S.csv`")
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE),
                   type=InputFile(".toml", what="vehicle model file"),
                   help="longitudinal-model values (TOML); "
                        "default config/vehicles/et17_vehicle.toml")
    p.add_argument("--json", type=OutputFile(".json"), help="write the study as JSON here")


def _run(args: argparse.Namespace) -> int:
    from controller.battery.pack import PackConfiguration, pack_parameters
    from controller.battery.params import load_cell_parameters
    from controller.config.loader import load_settings
    from controller.thermal.params import load_motor_thermal_parameters
    from sim_harness.margin.constraints import PackSetup
    from sim_harness.margin.record import load_record
    from sim_harness.margin.study import Limits, format_table, run_study
    from sim_harness.margin.vehicle_config import load_vehicle_toml

    settings = load_settings(args.config)
    vehicle = load_vehicle_toml(args.vehicle)
    names = tuple(u.name for u in settings.motor.units)
    thermal = load_motor_thermal_parameters(settings.resolve(settings.motor.thermal_params))
    rec = load_record(args.log, names, thermal.current.factor)
    b = settings.battery
    cell = load_cell_parameters(settings.resolve(b.cell_params))
    pack = PackSetup(pack_parameters(cell, PackConfiguration(b.n_series, b.n_parallel)),
                     soc0_fraction=float(rec.soc_pct[0]) / 100.0)
    limits = Limits(b.soc_min_fraction, settings.motor.t_max_c)
    study = run_study(rec, pack, thermal, limits, vehicle)
    print(f"Endurance margin study of {rec.source} ({rec.kind} record)\n")
    print(format_table(study, settings.limits.pack_discharge_max_a))
    if args.json:
        write_text_atomic(args.json, json.dumps(study.to_dict(), indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


COMMAND = Command(
    help="endurance margin study (Quilici et al. 2026, Table 4): scale power until SoC or "
         "motor temperature binds",
    add_arguments=_add_arguments,
    run=_run,
    description=__doc__,
)
