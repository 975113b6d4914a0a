"""What a ``powerctl`` subcommand is: a :class:`Command`.

Built-in commands are listed in ``controller.cli.BUILTIN_COMMANDS`` (module path, imported only
when chosen); a third-party package adds its own through the ``powerctl.commands`` entry points.
A name with a group, such as ``("fit", "battery")`` or the entry point ``fit.battery``, is the
nested subcommand ``powerctl fit battery``. ``add_arguments`` must be cheap (no scipy/matplotlib
imports) and should type its path arguments with :mod:`controller.cli_contract` (checked before
any work); heavy imports belong inside ``run`` so that ``powerctl run`` on the car never loads
the offline stack.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    """One ``powerctl`` subcommand."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str | None = None
