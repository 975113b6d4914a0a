"""The report's sections, one registry: name -> title and the function that writes it.

The functions are named by module path and imported only when their section runs, so the
command line (``--only``) is built without importing any section's dependencies.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim_harness.report.context import ReportContext


@dataclass(frozen=True)
class Section:
    """One report: ``DIR/<name>.md`` with its figures under ``DIR/<name>/``."""

    name: str
    title: str
    #: "module:function"; the function takes a :class:`ReportContext` and fills it
    target: str

    def load(self) -> Callable[[ReportContext], None]:
        """Import the section's function."""
        module, _, attribute = self.target.partition(":")
        fn: Callable[[ReportContext], None] = getattr(importlib.import_module(module), attribute)
        return fn


SECTIONS: dict[str, Section] = {s.name: s for s in (
    Section("battery", "Battery model: open loop and SoC EKF on the Panasonic 18650PF drive cycles",
            "sim_harness.report.battery:battery_section"),
    Section("limits", "Battery limits: horizon errors, optimistic windows and margin coverage",
            "sim_harness.report.limits:limits_section"),
    Section("vehicle", "Vehicle model on the BMW i3 trips",
            "sim_harness.report.vehicle:vehicle_section"),
    Section("thermal", "Motor thermal network (EMRAX 188 stator tooth): consistency check and"
            " calibration", "sim_harness.report.thermal:thermal_section"),
    Section("diagnose", "Residual loop: synthetic hidden effects and real records with an"
            " injected effect", "sim_harness.report.diagnose:diagnose_section"),
    Section("performance", "Performance: the benchmark suite on this machine",
            "sim_harness.report.performance:performance_section"),
)}
