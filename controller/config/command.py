"""``powerctl check-config F``: load and validate a config, its DBCs and parameter files."""

from __future__ import annotations

import argparse

from controller.cli_contract import InputFile
from controller.commands import Command
from controller.config.loader import load_settings


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=InputFile(".toml"), help="vehicle config file (TOML)")


def _run(args: argparse.Namespace) -> int:
    from controller.runtime.controller import Controller
    from controller.runtime.dbc import load_settings_dbc

    settings = load_settings(args.config)
    controller = Controller(settings, load_settings_dbc(settings))
    n_in = len(settings.inputs)
    n_msg = len(controller.signal_map.messages)
    print(
        f"{args.config}: OK — vehicle '{settings.vehicle.name}', {n_in} inputs from {n_msg}"
        f" messages, {len(settings.motor.units)} motors, cell model"
        f" '{controller.cell.name}' ({controller.cell.n_rc}RC)"
    )
    return 0


COMMAND = Command(
    help="validate a vehicle config file (keys, types, ranges, DBC names, parameter files)",
    add_arguments=_add_arguments,
    run=_run,
)
