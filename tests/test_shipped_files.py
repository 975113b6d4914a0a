"""What the repository ships speaks of the product alone: parameter files name their data by
relative name and sha256 (never a machine path), each cell file has its own name, and no code,
help, doc or config text points to tracker items, internal seed numbers or machine folders."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO

PARAMETER_FILES = sorted((REPO / "config").rglob("*.json"))
#: the text the project ships: code, tests, docs, config, build files
TEXT_ROOTS = ("controller", "sim_harness", "tools", "tests", "docs", "config", "dbc", "deploy")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".json", ".sh", ".dbc", ".txt", ".cfg", ".service", ""}
TOP_FILES = ("README.md", "Makefile", "pyproject.toml")
#: built by pieces so that this file does not match itself
INTERNAL = re.compile("|".join((r"\bissue " + r"[0-9]", r"\bseed " + r"00[0-9]",
                                "/" + "work/", "/" + "tmp/", "shared/" + "seeds")),
                      re.IGNORECASE)
ABSOLUTE = re.compile(r"(^|[\s'\"(=])(/[A-Za-z]|[A-Za-z]:\\)")


def _strings(obj: Any, where: str = "") -> Iterator[tuple[str, str]]:
    """Every string value in a JSON document with its key path."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield from _strings(value, f"{where}.{key}")
    elif isinstance(obj, list):
        for n, value in enumerate(obj):
            yield from _strings(value, f"{where}[{n}]")
    elif isinstance(obj, str):
        yield where, obj


def _file_entries(obj: Any) -> Iterator[dict[str, Any]]:
    """Every provenance entry that names one input (a dict with a ``file``, ``path`` or
    ``document``)."""
    if isinstance(obj, dict):
        if any(isinstance(obj.get(k), str) for k in ("file", "path", "document")):
            yield obj
        for value in obj.values():
            yield from _file_entries(value)
    elif isinstance(obj, list):
        for value in obj:
            yield from _file_entries(value)


def _provenance(path: Path) -> dict[str, Any]:
    doc = json.loads(path.read_text(encoding="utf-8"))
    prov = doc.get("provenance", {})
    assert isinstance(prov, dict), f"{path.name}: provenance is not a table"
    return prov


@pytest.mark.parametrize("path", PARAMETER_FILES, ids=lambda p: p.name)
def test_provenance_has_no_machine_path(path: Path) -> None:
    for where, text in _strings(_provenance(path)):
        assert not ABSOLUTE.search(text), f"{path.name} provenance{where}: {text[:80]}"
        assert not INTERNAL.search(text), f"{path.name} provenance{where}: {text[:80]}"


@pytest.mark.parametrize("path", PARAMETER_FILES, ids=lambda p: p.name)
def test_every_named_input_file_carries_its_sha256(path: Path) -> None:
    entries = list(_file_entries(_provenance(path)))
    inputs = [e for e in entries if "sha256" in e or "role" in e or "test" in e or "dataset" in e
              or "document" in e]
    for entry in inputs:
        assert re.fullmatch(r"[0-9a-f]{64}", str(entry.get("sha256", ""))), (path.name, entry)


def test_each_shipped_cell_file_has_its_own_name() -> None:
    names: dict[str, str] = {}
    for path in sorted((REPO / "config" / "cells").glob("*.json")):
        name = json.loads(path.read_text(encoding="utf-8"))["name"]
        assert name not in names, f"{path.name} and {names.get(name)} are both named {name!r}"
        names[name] = path.name


def _shipped_text_files() -> Iterator[Path]:
    for top in TOP_FILES:
        yield REPO / top
    for root in TEXT_ROOTS:
        for path in sorted((REPO / root).rglob("*")):
            if (path.is_file() and path.suffix in TEXT_SUFFIXES and "__pycache__" not in path.parts
                    and REPO / "tests" / "data" not in path.parents):  # recorded logs
                yield path


def test_no_tracker_seed_or_machine_references() -> None:
    hits = []
    for path in _shipped_text_files():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary (a figure, a recorded log)
        for n, line in enumerate(text.splitlines(), 1):
            if INTERNAL.search(line):
                hits.append(f"{path.relative_to(REPO)}:{n}: {line.strip()[:80]}")
    assert not hits, "\n".join(hits)
