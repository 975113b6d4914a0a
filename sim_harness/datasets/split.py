"""A declared split of a data set's drive cycles: which records FIT, which CHOOSE (the residual
loop's validation records) and which only SCORE, per ambient temperature.

The file (TOML, ``config/splits/``) is read strictly, like every input file: an unknown or
missing key, a wrong type, an empty role, a cycle in two roles, an ambient listed twice → one
line naming the file and what was expected. :func:`resolve` maps each cycle name to the one
registered file of that ambient (``holdout/`` is never in the registry).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from controller.config.loader import read_toml
from controller.config.typed import bounds, build_file
from controller.errors import ConfigError, DataError
from sim_harness.datasets.registry import DatasetFile, Registry, drive_cycle_name

FORMAT_VERSION = 1
#: The roles of a split, in the order the route uses them.
ROLES = ("fit", "choose", "score")


@dataclass(frozen=True)
class AmbientSplit:
    """The roles of the drive cycles at one ambient temperature [°C] (cycle short names)."""

    temperature_c: float = field(metadata=bounds(min=-40.0, max=80.0))
    fit: tuple[str, ...]
    choose: tuple[str, ...]
    score: tuple[str, ...]

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for role in ROLES:
            names = getattr(self, role)
            if not names:
                raise ValueError(f"ambient {self.temperature_c:g} °C: role '{role}' is empty "
                                 "(expected at least one cycle)")
            for name in names:
                if name in seen:
                    raise ValueError(
                        f"ambient {self.temperature_c:g} °C: cycle '{name}' is in "
                        f"'{seen[name]}' and '{role}' (expected each cycle in one role)")
                seen[name] = role


@dataclass(frozen=True)
class SplitFile:
    """The keys of a split file; ``base_params`` is relative to the split file."""

    dataset: str = field(metadata=bounds(nonempty=True))
    base_params: str = field(metadata=bounds(nonempty=True))
    ambient: tuple[AmbientSplit, ...]

    def __post_init__(self) -> None:
        if not self.ambient:
            raise ValueError("no [[ambient]] table (expected one per ambient temperature)")
        temps = [a.temperature_c for a in self.ambient]
        dup = sorted({t for t in temps if temps.count(t) > 1})
        if dup:
            raise ValueError(f"ambient {dup[0]:g} °C is listed twice (expected one table each)")


@dataclass(frozen=True)
class Split:
    """A declared split (module docstring) and the file it was read from."""

    file: SplitFile
    source: Path

    @property
    def dataset(self) -> str:
        """The data set whose drive cycles the split names."""
        return self.file.dataset

    @property
    def ambient(self) -> tuple[AmbientSplit, ...]:
        """The roles per ambient temperature."""
        return self.file.ambient

    def base_params_path(self) -> Path:
        """The base cell parameter file, resolved against the split file's folder."""
        return (self.source.parent / self.file.base_params).resolve()


def load_split(path: str | Path) -> Split:
    """Read and check a split file (one-line :class:`ConfigError` on any problem)."""
    p = Path(path)
    data, _raw = read_toml(p, "split file")
    split = Split(build_file(SplitFile, data, str(p), FORMAT_VERSION), p)
    if not split.base_params_path().is_file():
        raise ConfigError(f"{p}: key 'base_params': {split.file.base_params} not found "
                          "(expected a cell parameter file, relative to the split file)")
    return split


@dataclass(frozen=True)
class ResolvedSplit:
    """The registered files of each role (ambients in the split's order)."""

    split: Split
    records: dict[str, tuple[DatasetFile, ...]]

    def names(self, role: str) -> list[str]:
        """The relative data-set names (``dataset/path``) of a role's records."""
        return [f"{e.dataset}/{e.path}" for e in self.records[role]]


def resolve(split: Split, registry: Registry) -> ResolvedSplit:
    """Each cycle of each role → the one registered drive-cycle file at that held ambient
    (one-line :class:`DataError` naming the cycles that are there when one is not)."""
    records: dict[str, list[DatasetFile]] = {role: [] for role in ROLES}
    for amb in split.ambient:
        found = [e for e in registry.select(dataset=split.dataset, test="drive_cycles",
                                            ambient_c=amb.temperature_c, ambient_kind="chamber")
                 if "LA92_NN" not in e.name]
        by_cycle: dict[str, list[DatasetFile]] = {}
        for e in found:
            by_cycle.setdefault(drive_cycle_name(e.name), []).append(e)
        for role in ROLES:
            for name in getattr(amb, role):
                hits = by_cycle.get(name, [])
                if len(hits) != 1:
                    there = ", ".join(sorted(by_cycle)) or "none"
                    raise DataError(
                        f"{split.source}: {role} cycle '{name}' at {amb.temperature_c:g} °C: "
                        f"{len(hits)} registered {split.dataset} drive cycles match (expected "
                        f"one; there: {there})")
                registry.verify(hits[0])
                records[role].append(hits[0])
    return ResolvedSplit(split, {role: tuple(v) for role, v in records.items()})
