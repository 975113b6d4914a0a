"""Which records a cell parameter file was fitted on or chose its effects on (its provenance).

``powerctl diagnose battery --save-params`` records ``calibration_file`` / ``validation_file``
(and their sha256); the refit route (``powerctl diagnose refit``) ``calibration_records`` /
``validation_records`` (name -> sha256). A record matches by file name or by sha256.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

#: What each provenance key says about the records it names: "fit" (the parameters were fitted
#: on them) or "chose" (the loop chose its effects on them).
_ROLES = {
    "calibration_file": "fit", "calibration_sha256": "fit", "calibration_records": "fit",
    "validation_file": "chose", "validation_sha256": "chose", "validation_records": "chose",
}


def _strings(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, Sequence):
        return [v for v in value if isinstance(v, str)]
    return []


def _known(provenance: Mapping[str, Any]) -> dict[str, str]:
    """Every file name and sha256 the provenance names -> its role ("fit" wins over "chose")."""
    known: dict[str, str] = {}
    for key, role in _ROLES.items():
        value = provenance.get(key)
        if isinstance(value, Mapping):  # name -> sha256
            tokens = [Path(n).name for n in _strings(list(value))] + _strings(list(value.values()))
        elif key.endswith("sha256"):
            tokens = _strings(value)
        else:
            tokens = [Path(n).name for n in _strings(value)]
        for token in tokens:
            if known.get(token) != "fit":
                known[token] = role
    return known


def seen_roles(provenance: Mapping[str, Any], paths: Sequence[Path]) -> list[str | None]:
    """Per path: "fit", "chose" or None (not named by ``provenance``: unseen by the fit)."""
    from sim_harness.datasets.registry import sha256_of

    known = _known(provenance)
    if not known:
        return [None] * len(paths)
    roles: list[str | None] = []
    for path in paths:
        role = known.get(path.name)
        if role is None:
            role = known.get(sha256_of(path))
        roles.append(role)
    return roles
