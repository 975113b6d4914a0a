"""The data a report section reads: the registry, or a one-line :class:`DataMissing`."""

from __future__ import annotations

from pathlib import Path

from controller.errors import InputError
from sim_harness.datasets.registry import PANASONIC, Registry, load_registry
from sim_harness.report.context import DataMissing, ReportContext

BMW_FOLDER = "bmw-i3-real-driving"


def registry_of(ctx: ReportContext) -> Registry:
    """The Panasonic data registry under the context's data folder."""
    if ctx.data_dir is None:
        raise DataMissing("no data folder (give --data-dir or set POWERCTL_DATA)")
    try:
        registry = load_registry(ctx.data_dir)
    except InputError as exc:
        raise DataMissing(str(exc)) from None
    if not registry.select(dataset=PANASONIC):
        raise DataMissing(f"the {PANASONIC} data set is not in the data folder"
                          " (expected <data folder>/panasonic-18650pf/MANIFEST.csv)")
    return registry


def bmw_folder(ctx: ReportContext) -> Path:
    """The BMW i3 trips' folder under the context's data folder."""
    if ctx.data_dir is None or not (ctx.data_dir / BMW_FOLDER).is_dir():
        raise DataMissing(f"the {BMW_FOLDER} data set is not in the data folder"
                          " (give --data-dir or set POWERCTL_DATA)")
    return ctx.data_dir / BMW_FOLDER
