"""``powerctl data convert FILE.mat ... --out DIR``: Panasonic 18650PF ``.mat`` → generic cell CSV.

Each input is read by the project's one cell-record loader
(``sim_harness.datasets.loaders.load_record``, with the same checks as every command that reads cell
records) and written as ``DIR/<name>.csv`` with the columns ``time_s, current_a, voltage_v,
temperature_c``: time [s] from the record's first sample, current [A] DISCHARGE POSITIVE (the
Panasonic files log discharge negative: the sign is flipped), terminal voltage [V], cell
temperature [°C] (the case thermocouple ``Battery_Temp_degC``; the chamber temperature where that
column is empty). Every sample is kept (no resampling). The CSV is what ``fit battery --drive``,
``validate battery --data`` and ``diagnose battery --data/--validate`` read.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from controller.cli_contract import InputFile, OutputDir
from controller.commands import Command
from controller.errors import InputError

COLUMNS_HELP = ("time_s (from the first sample), current_a (A, discharge POSITIVE: the sign of the "
                "Panasonic files is flipped), voltage_v (V), temperature_c (°C, case thermocouple; "
                "chamber where that column is empty)")


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", metavar="FILE.mat",
                   type=InputFile(".mat", what="Panasonic .mat record"),
                   help="Panasonic 18650PF .mat records (MATLAB struct 'meas')")
    p.add_argument("--out", required=True, metavar="DIR", type=OutputDir(),
                   help="folder for the CSVs (created), one DIR/<name>.csv per input with the "
                        "columns " + COLUMNS_HELP)


def convert_files(files: list[str], out_dir: str | Path) -> list[tuple[Path, int]]:
    """Convert each ``.mat`` (checked by the command's path types) to ``out_dir/<stem>.csv``;
    return (path, rows) per file."""
    from sim_harness.datasets.loaders import load_record, write_csv_record

    out = Path(out_dir)
    sources = [Path(f) for f in files]
    stems = [s.stem for s in sources]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise InputError(f"two inputs would write the same DIR/{dup[0]}.csv: rename one")
    records = [load_record(src) for src in sources]  # every input read before any output
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create folder ({exc.strerror})") from None
    written = []
    for src, record in zip(sources, records, strict=True):
        dest = out / f"{src.stem}.csv"
        written.append((dest, write_csv_record(record, dest)))
    return written


def _run(args: argparse.Namespace) -> int:
    for dest, rows in convert_files(list(args.files), args.out):
        print(f"wrote {dest} ({rows} rows)")
    return 0


CONVERT = Command(
    help="convert Panasonic 18650PF .mat records to the generic cell CSV",
    add_arguments=_add_arguments,
    run=_run,
    description="Write each FILE.mat as DIR/<name>.csv with the columns " + COLUMNS_HELP
    + ". Every sample is kept; the CSV is what fit battery --drive, validate battery and "
    "diagnose battery read.",
)
