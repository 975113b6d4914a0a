"""powerctl controller: what runs on the vehicle computer.

Nothing in this package imports :mod:`sim_harness`; the offline tools build on this package.
"""

from controller._compiled import _install_guard

__version__ = "0.1.0"

_install_guard()
