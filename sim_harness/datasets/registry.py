"""Registry of the measured data sets in ``../shared/data`` (names, files, sha256 from manifests).

The data folder comes from ``--data-dir``, else the ``POWERCTL_DATA`` environment variable, else
``<repo>/../shared/data`` when it exists. Only data sets with a ``MANIFEST.csv`` are registered
(today: ``panasonic-18650pf``); the ``holdout`` folder is never registered.
"""

from __future__ import annotations

import csv
import hashlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from controller.errors import DataError

DATA_ENV = "POWERCTL_DATA"
PANASONIC = "panasonic-18650pf"
_EXCLUDED = frozenset({"holdout"})
_MANIFEST_COLUMNS = ("path", "ambient_degC", "ambient", "test", "bytes", "sha256", "original_path")


@dataclass(frozen=True)
class DatasetFile:
    """One registered file: ``path`` is relative to its data-set folder."""

    dataset: str
    path: str
    ambient_c: float
    ambient_kind: str  # "chamber" (held) or "rising" (the chamber warms during the test)
    test: str  # manifest test kind: hppc, drive_cycles, c20_ocv_and_capacity, ...
    size_bytes: int
    sha256: str
    original_path: str

    @property
    def name(self) -> str:
        """File name without folder and suffix."""
        return Path(self.path).stem


def repo_root() -> Path:
    """The project checkout this module lives in."""
    return Path(__file__).resolve().parents[2]


def default_data_dir() -> Path | None:
    """``POWERCTL_DATA`` if set, else ``<repo>/../shared/data`` if it exists, else None."""
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    candidate = repo_root().parent / "shared" / "data"
    return candidate if candidate.is_dir() else None


def resolve_data_dir(data_dir: str | Path | None = None) -> Path:
    """The data folder to use; DataError (one line) when none is found."""
    chosen = Path(data_dir) if data_dir is not None else default_data_dir()
    if chosen is None:
        raise DataError(
            f"no data folder: pass --data-dir or set {DATA_ENV} (default <repo>/../shared/data "
            "does not exist)"
        )
    if not chosen.is_dir():
        raise DataError(f"data folder {chosen} does not exist (expected a directory of data sets)")
    return chosen


def sha256_of(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _read_manifest(dataset: str, manifest: Path) -> list[DatasetFile]:
    try:
        with manifest.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in _MANIFEST_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise DataError(f"{manifest}: missing column(s) {', '.join(missing)}")
            rows = []
            for lineno, row in enumerate(reader, start=2):
                try:
                    rows.append(
                        DatasetFile(
                            dataset=dataset,
                            path=row["path"],
                            ambient_c=float(row["ambient_degC"]),
                            ambient_kind=row["ambient"],
                            test=row["test"],
                            size_bytes=int(row["bytes"]),
                            sha256=row["sha256"].strip().lower(),
                            original_path=row["original_path"],
                        )
                    )
                except (TypeError, ValueError) as exc:
                    raise DataError(f"{manifest} line {lineno}: bad value ({exc})") from None
    except OSError as exc:
        raise DataError(f"cannot read manifest {manifest}: {exc.strerror}") from None
    return rows


@dataclass(frozen=True)
class Registry:
    """All registered files under one data folder."""

    root: Path
    files: tuple[DatasetFile, ...]

    def __iter__(self) -> Iterator[DatasetFile]:
        return iter(self.files)

    def path_of(self, entry: DatasetFile) -> Path:
        """Absolute path of a registered file."""
        return self.root / entry.dataset / entry.path

    def select(
        self,
        dataset: str | None = None,
        test: str | None = None,
        ambient_c: float | None = None,
        ambient_kind: str | None = None,
        contains: str | None = None,
    ) -> list[DatasetFile]:
        """Registered files matching every given filter (``contains``: substring of the name)."""
        out = []
        for f in self.files:
            if dataset is not None and f.dataset != dataset:
                continue
            if test is not None and f.test != test:
                continue
            if ambient_c is not None and f.ambient_c != ambient_c:
                continue
            if ambient_kind is not None and f.ambient_kind != ambient_kind:
                continue
            if contains is not None and contains not in f.name:
                continue
            out.append(f)
        return out

    def one(self, **filters: str | float) -> DatasetFile:
        """Exactly one registered file matching ``select(**filters)``; DataError otherwise."""
        found = self.select(**filters)  # type: ignore[arg-type]
        if len(found) != 1:
            raise DataError(f"expected one registered file for {filters}, found {len(found)}")
        return found[0]

    def lookup(self, path: str | Path) -> DatasetFile | None:
        """The registry entry of an absolute or relative file path, or None if not registered."""
        try:
            resolved = Path(path).resolve()
        except OSError:
            return None
        for f in self.files:
            if self.path_of(f).resolve() == resolved:
                return f
        return None

    def verify(self, entry: DatasetFile) -> Path:
        """Path of ``entry`` after checking it exists and its sha256 matches the manifest."""
        path = self.path_of(entry)
        if not path.is_file():
            raise DataError(f"registered file missing: {path}")
        actual = sha256_of(path)
        if actual != entry.sha256:
            raise DataError(
                f"checksum mismatch for {path}: sha256 {actual[:12]}…, manifest says "
                f"{entry.sha256[:12]}…"
            )
        return path


#: Short names of the Panasonic 18650PF drive cycles, in the order the docs list them.
PANASONIC_DRIVE_CYCLES = ("Cycle_1", "Cycle_2", "Cycle_3", "Cycle_4", "US06", "HWFTa", "HWFTb",
                          "HWFET", "LA92", "NN", "UDDS")


def drive_cycle_name(file_name: str) -> str:
    """Short drive-cycle name (``Cycle_1`` … ``UDDS``) in a file name, else the name itself."""
    return next((c for c in PANASONIC_DRIVE_CYCLES if c in file_name), file_name)


def validation_drive_cycles(
    registry: Registry, temperatures_c: list[float] | None = None
) -> list[DatasetFile]:
    """The Panasonic drive cycles ``validate battery --drive-cycles`` runs: every one at a held
    ambient (optionally only at ``temperatures_c``), without the concatenated LA92+NN file, which
    repeats those two cycles and starts mid-discharge."""
    return [
        e for e in registry.select(dataset=PANASONIC, test="drive_cycles", ambient_kind="chamber")
        if "LA92_NN" not in e.name and (temperatures_c is None or e.ambient_c in temperatures_c)
    ]


def load_registry(data_dir: str | Path | None = None) -> Registry:
    """Read every ``<data_dir>/<dataset>/MANIFEST.csv`` (holdout excluded)."""
    root = resolve_data_dir(data_dir)
    files: list[DatasetFile] = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and p.name not in _EXCLUDED):
        manifest = sub / "MANIFEST.csv"
        if manifest.is_file():
            files.extend(_read_manifest(sub.name, manifest))
    return Registry(root=root, files=tuple(files))
