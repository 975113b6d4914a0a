"""Measured data sets: registry (files + sha256) and loaders (discharge-positive cell records)."""

from sim_harness.datasets.loaders import (
    CSV_COLUMNS,
    CellRecord,
    load_csv_record,
    load_panasonic_mat,
    load_record,
    write_csv_record,
)
from sim_harness.datasets.registry import (
    DATA_ENV,
    PANASONIC,
    DatasetFile,
    Registry,
    default_data_dir,
    load_registry,
    resolve_data_dir,
    sha256_of,
)

__all__ = [
    "CSV_COLUMNS",
    "DATA_ENV",
    "PANASONIC",
    "CellRecord",
    "DatasetFile",
    "Registry",
    "default_data_dir",
    "load_csv_record",
    "load_panasonic_mat",
    "load_record",
    "load_registry",
    "resolve_data_dir",
    "sha256_of",
    "write_csv_record",
]
