"""``powerctl`` command line: a static table of the built-in commands, plus plug-ins.

The built-in commands are named here by module path and imported only when chosen (all of them for
the top-level ``--help``), so a checkout works without installed metadata
(``python -m controller.cli --help``) and ``powerctl run`` never imports the offline tools.
Third-party commands still come through the ``powerctl.commands`` entry points; a built-in name
wins over an entry point of the same name. A command whose optional dependency is missing reports
that instead of breaking the others (the cantools pattern).

Every command gets the same contract (:mod:`controller.cli_contract`): usage errors and bad input
in one line with exit code 2, Ctrl-C one line with exit code 130 (``run`` handles its own signals
and exits 0 after its last frame).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

from controller import __version__
from controller.cli_contract import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    OneLineParser,
    forget_escaped_interrupt,
    one_line,
    report_interrupted,
)
from controller.commands import Command
from controller.errors import InputError

ENTRY_POINT_GROUP = "powerctl.commands"

#: What a command whose offline library is missing tells the user to install.
OFFLINE_EXTRA_HINT = "install the offline extra: pip install '.[offline]'"
#: The offline packages (the ``offline`` extra and the tools built on it).
OFFLINE_PACKAGES = ("sim_harness", "scipy", "matplotlib", "tqdm", "filterpy")

#: The built-in commands: words -> "module:attribute" of their :class:`Command`.
#: Adding a command is one line here (a nested one, e.g. ("fit", "battery"), joins its group).
BUILTIN_COMMANDS: dict[tuple[str, ...], str] = {
    ("run",): "controller.service:COMMAND",
    ("check-config",): "controller.config.command:COMMAND",
    ("replay",): "sim_harness.replay.command:COMMAND",
    ("margin",): "sim_harness.margin.command:COMMAND",
    ("resim",): "sim_harness.resim.command:COMMAND",
    ("bench",): "sim_harness.bench.command:COMMAND",
    ("monitor",): "sim_harness.monitor.command:COMMAND",
    ("report",): "sim_harness.report.command:REPORT",
    ("fit", "battery"): "sim_harness.identify.command:FIT_BATTERY",
    ("fit", "thermal"): "sim_harness.thermal.command:FIT_THERMAL",
    ("fit", "vehicle"): "sim_harness.vehicle.command:FIT_VEHICLE",
    ("validate", "battery"): "sim_harness.validate.command:VALIDATE_BATTERY",
    ("validate", "limits"): "sim_harness.validate.limits_command:VALIDATE_LIMITS",
    ("validate", "vehicle"): "sim_harness.vehicle.command:VALIDATE_VEHICLE",
    ("thermal", "describe"): "sim_harness.thermal.command:DESCRIBE",
    ("thermal", "check"): "sim_harness.thermal.command:CHECK",
    ("sim", "endurance"): "sim_harness.sim.command:ENDURANCE",
    ("diagnose", "battery"): "sim_harness.diagnose.command:DIAGNOSE_BATTERY",
    ("diagnose", "thermal"): "sim_harness.diagnose.command:DIAGNOSE_THERMAL",
    ("diagnose", "vehicle"): "sim_harness.diagnose.command:DIAGNOSE_VEHICLE",
    ("diagnose", "blind"): "sim_harness.diagnose.command:DIAGNOSE_BLIND",
    ("diagnose", "refit"): "sim_harness.diagnose.refit_command:REFIT",
    ("data", "convert"): "sim_harness.data.command:CONVERT",
}

#: One-line summaries of the command groups (nested subcommands).
GROUP_HELP = {
    "fit": "fit model parameters to measured data (battery, thermal, vehicle)",
    "validate": "validate fitted models on data the fit never saw",
    "thermal": "motor thermal network: describe its parameters, run the consistency check",
    "sim": "closed-loop software-in-the-loop simulation",
    "diagnose": "residual analysis: find the effect a model lacks, add it, report before/after",
    "data": "convert measured data files",
}


def command_table() -> dict[tuple[str, ...], str]:
    """Every command: the built-in table, plus entry-point commands it does not name."""
    table = dict(BUILTIN_COMMANDS)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        table.setdefault(tuple(ep.name.split(".")), ep.value)
    return table


def _load(target: str) -> Command | str:
    """Import one command (``module:attribute``); on failure a one-line reason, not a raise."""
    module_name, _, attribute = target.partition(":")
    try:
        obj = getattr(importlib.import_module(module_name), attribute)
    except ImportError as exc:
        return f"unavailable ({exc})"
    except AttributeError:
        return f"unavailable ({target} does not exist)"
    if not isinstance(obj, Command):
        return f"unavailable ({target} is not a Command)"
    return obj


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    """Build the parser; import only the command named in ``argv`` (all of them for ``--help``)."""
    parser = OneLineParser(
        prog="powerctl",
        description="Predictive power-management controller for electric race cars and light EVs.",
    )
    parser.add_argument("--version", action="version", version=f"powerctl {__version__}")
    words = [a for a in argv if not a.startswith("-")]
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction[OneLineParser]] = {}
    for path, target in sorted(command_table().items()):
        # Import only the commands under the first word given (all of them for bare --help).
        cmd = _load(target) if not words or words[0] == path[0] else None
        if len(path) == 1:
            _add(top, path[0], cmd)
            continue
        group_name = path[0]
        if group_name not in groups:
            gp = top.add_parser(group_name, help=GROUP_HELP.get(group_name, group_name),
                                description=GROUP_HELP.get(group_name))
            gp.set_defaults(_group=gp)
            groups[group_name] = gp.add_subparsers(dest="subcommand", metavar="SUBCOMMAND",
                                                   parser_class=OneLineParser)
        _add(groups[group_name], path[1], cmd)
    return parser


def _add(
    sub: argparse._SubParsersAction[OneLineParser], name: str, cmd: Command | str | None
) -> None:
    if isinstance(cmd, Command):
        p = sub.add_parser(name, help=cmd.help, description=cmd.description or cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_command=cmd)
    elif isinstance(cmd, str):
        p = sub.add_parser(name, help=cmd, add_help=False)
        p.add_argument("_ignored", nargs="*", help=argparse.SUPPRESS)
        p.set_defaults(_unavailable=cmd)
    else:
        sub.add_parser(name)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``powerctl`` console script; returns the process exit code."""
    try:
        return _run_command(list(sys.argv[1:] if argv is None else argv))
    finally:
        forget_escaped_interrupt()  # a command that handled Ctrl-C (monitor: 0) keeps its code


def _run_command(args_list: list[str]) -> int:
    try:
        parser = build_parser(args_list)
        try:
            args, extra = parser.parse_known_args(args_list)
            if extra and not getattr(args, "_unavailable", None):
                parser.parse_args(args_list)  # the usual one-line usage error
        except SystemExit as exc:  # a usage error (one line, printed) or --help / --version
            return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
        if getattr(args, "_unavailable", None):
            print(f"powerctl: error: this command is {args._unavailable}; {OFFLINE_EXTRA_HINT}",
                  file=sys.stderr)
            return EXIT_BAD_INPUT
        cmd: Command | None = getattr(args, "_command", None)
        if cmd is None:
            # a group without its subcommand lists the group's subcommands
            (getattr(args, "_group", None) or parser).print_help(sys.stderr)
            return EXIT_BAD_INPUT
        return cmd.run(args)
    except InputError as exc:
        print(f"powerctl: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ModuleNotFoundError as exc:  # an offline library imported when the work needs it
        if (exc.name or "").split(".")[0] not in OFFLINE_PACKAGES:
            raise
        print(f"powerctl: error: {one_line(exc)}; {OFFLINE_EXTRA_HINT}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        return report_interrupted(str(exc))
    except BrokenPipeError:
        return EXIT_FAILED  # the reader of our output went away (e.g. `| head`)
    except OSError as exc:
        # a file system refusal during the work (disk full, permissions changed): one line
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"powerctl: error: {where}{one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
