"""``powerctl`` command line: subcommands come from the ``powerctl.commands`` entry points.

Only the chosen subcommand's module is imported, so a subcommand whose optional dependency is
missing reports that instead of breaking the others (the cantools pattern).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib.metadata import EntryPoint, entry_points

from controller import __version__
from controller.commands import Command
from controller.errors import InputError

ENTRY_POINT_GROUP = "powerctl.commands"

#: One-line summaries of the command groups (nested subcommands).
GROUP_HELP = {
    "fit": "fit model parameters to measured data (battery, thermal, vehicle)",
    "validate": "validate fitted models on data the fit never saw",
    "thermal": "motor thermal network: describe its parameters, run the consistency check",
    "sim": "closed-loop software-in-the-loop simulation",
    "diagnose": "residual analysis: find the effect a model lacks, add it, report before/after",
    "data": "convert measured data files",
}


def _command_entry_points() -> dict[tuple[str, ...], EntryPoint]:
    found: dict[tuple[str, ...], EntryPoint] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found[tuple(ep.name.split("."))] = ep
    return found


def _load(ep: EntryPoint) -> Command | str:
    """Load one command; on failure return a one-line reason instead of raising."""
    try:
        obj = ep.load()
    except ImportError as exc:
        return f"unavailable ({exc})"
    if not isinstance(obj, Command):
        return f"unavailable (entry point {ep.value} is not a Command)"
    return obj


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    """Build the parser; load only the command named in ``argv`` (all of them for ``--help``)."""
    parser = argparse.ArgumentParser(
        prog="powerctl",
        description="Predictive power-management controller for electric race cars and light EVs.",
    )
    parser.add_argument("--version", action="version", version=f"powerctl {__version__}")
    commands = _command_entry_points()
    words = [a for a in argv if not a.startswith("-")]
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction[argparse.ArgumentParser]] = {}
    for path in sorted(commands):
        # Import only the commands under the first word given (all of them for bare --help).
        cmd = _load(commands[path]) if not words or words[0] == path[0] else None
        if len(path) == 1:
            _add(top, path[0], cmd)
            continue
        group_name = path[0]
        if group_name not in groups:
            gp = top.add_parser(group_name, help=GROUP_HELP.get(group_name, group_name))
            groups[group_name] = gp.add_subparsers(dest="subcommand", metavar="SUBCOMMAND")
        _add(groups[group_name], path[1], cmd)
    return parser


def _add(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str, cmd: Command | str | None
) -> None:
    if isinstance(cmd, Command):
        p = sub.add_parser(name, help=cmd.help, description=cmd.description or cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_command=cmd)
    elif isinstance(cmd, str):
        p = sub.add_parser(name, help=cmd)
        p.set_defaults(_unavailable=cmd)
    else:
        sub.add_parser(name)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``powerctl`` console script; returns the process exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    if getattr(args, "_unavailable", None):
        print(f"powerctl: this command is {args._unavailable}", file=sys.stderr)
        return 2
    cmd: Command | None = getattr(args, "_command", None)
    if cmd is None:
        parser.print_help()
        return 2
    try:
        return cmd.run(args)
    except InputError as exc:
        print(f"powerctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
