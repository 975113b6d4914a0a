"""The model-error term of the limits' voltage margin, as stored in a cell parameter file.

The voltage constraints of the limit calculator keep ``V − k·σ_V ≥ V_min`` (``V + k·σ_V ≤ V_max``)
over the horizon, with [V, cell level]::

    k·σ_V(soc, T, H, i) = sqrt(ΔOCV² + (k·σ_model(soc, T, H, i))²),
    ΔOCV = OCV(soc_H) − OCV(soc_H ∓ k·σ_soc),
    σ_model(soc, T, H, i) = a(soc, T, H) + b(soc, T, H)·|i|

``σ_soc`` is the EKF's SoC standard deviation, ``soc_H`` the SoC at the checked point (reached at
the horizon's end under the current ``i``), ``σ_model`` the model's own horizon error stored here
(``controller/limits/battery_limits.py`` applies it; ``docs/limits.md``): a current-independent
part ``a`` [V] and a resistance error ``b`` [Ω] times the cell current magnitude [A] (the current
the limit solver tests, so a harder request gets a wider margin). File layout (optional key
``voltage_margin`` of the cell file)::

    "voltage_margin": {
        "kind": "calibrated" | "a_priori",
        "horizons_s": [2.0, 10.0, 30.0],
        "model_error_v": [table, ...],     # a: one SoC × temperature table [V] per horizon
        "resistance_error_ohm": [table, ...],  # optional, b: one table [Ω] per horizon
        "provenance": {"method": str, ...}  # how the values were obtained (data sets by name)
    }

Between listed horizons σ_model is interpolated linearly in H, outside them clamped. Without
``resistance_error_ohm`` b = 0 (σ_model independent of the current, the earlier layout). A cell
file without the key has no model-error term (σ_model = 0: the SoC term alone).
"""

from __future__ import annotations

import itertools
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any

from controller.battery.tables import Table2D

KINDS = ("calibrated", "a_priori")


@dataclass(frozen=True)
class ModelErrorTerm:
    """σ_model(soc, T, H, i) [V, cell level] per horizon [s] (see the module docstring)."""

    kind: str
    horizons_s: tuple[float, ...]
    model_error_v: tuple[Table2D, ...]
    provenance: dict[str, Any]
    #: b [Ω] per horizon; empty: no current dependence (b = 0)
    resistance_error_ohm: tuple[Table2D, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "horizons_s", tuple(float(h) for h in self.horizons_s))
        object.__setattr__(self, "model_error_v", tuple(self.model_error_v))
        object.__setattr__(self, "resistance_error_ohm", tuple(self.resistance_error_ohm))
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        h = self.horizons_s
        if not h or any(not x > 0.0 for x in h) or any(b <= a for a, b in itertools.pairwise(h)):
            raise ValueError(f"horizons_s must be increasing positive seconds, got {list(h)}")
        if len(self.model_error_v) != len(h):
            raise ValueError(
                f"model_error_v needs one table per horizon ({len(h)}), "
                f"got {len(self.model_error_v)}"
            )
        if self.resistance_error_ohm and len(self.resistance_error_ohm) != len(h):
            raise ValueError(
                f"resistance_error_ohm needs one table per horizon ({len(h)}), "
                f"got {len(self.resistance_error_ohm)}"
            )
        for key, unit, tables in (("model_error_v", "V", self.model_error_v),
                                  ("resistance_error_ohm", "ohm", self.resistance_error_ohm)):
            for k, t in enumerate(tables):
                if not isinstance(t, Table2D):
                    raise ValueError(f"{key}[{k}] must be a SoC × temperature table")
                if not (t.values >= 0.0).all():
                    raise ValueError(f"{key}[{k}].values must all be >= 0 {unit}")
                if t.soc_grid[0] < 0.0 or t.soc_grid[-1] > 1.0:
                    raise ValueError(f"{key}[{k}].soc_grid must lie within 0..1")
        if not isinstance(self.provenance, dict) or not isinstance(
            self.provenance.get("method"), str
        ):
            raise ValueError("provenance must be an object with a 'method' string")

    def sigma_v(self, soc: float, temp_c: float, horizon_s: float, current_a: float = 0.0,
                ) -> float:
        """σ_model [V] at ``soc`` (fraction), ``temp_c`` [°C], ``horizon_s`` [s] and the cell
        current ``current_a`` [A] (its magnitude counts)."""
        a = self._interpolate(self.model_error_v, soc, temp_c, horizon_s)
        if not self.resistance_error_ohm:
            return a
        return a + abs(current_a) * self.resistance_ohm(soc, temp_c, horizon_s)

    def resistance_ohm(self, soc: float, temp_c: float, horizon_s: float) -> float:
        """b [Ω]: how much σ_model grows per ampere of cell current (0 without the key)."""
        if not self.resistance_error_ohm:
            return 0.0
        return self._interpolate(self.resistance_error_ohm, soc, temp_c, horizon_s)

    def _interpolate(self, tables: tuple[Table2D, ...], soc: float, temp_c: float,
                     horizon_s: float) -> float:
        """One value per horizon's table at (soc, temp_c), linear in H, clamped outside."""
        h = self.horizons_s
        if horizon_s <= h[0]:
            return tables[0](soc, temp_c)
        if horizon_s >= h[-1]:
            return tables[-1](soc, temp_c)
        j = bisect_right(h, horizon_s) - 1
        w = (horizon_s - h[j]) / (h[j + 1] - h[j])
        return (1.0 - w) * tables[j](soc, temp_c) + w * tables[j + 1](soc, temp_c)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the file layout of the module docstring; ``resistance_error_ohm``
        only when the term has one, so files without it are written as before)."""
        out: dict[str, Any] = {
            "kind": self.kind,
            "horizons_s": list(self.horizons_s),
            "model_error_v": [t.to_dict() for t in self.model_error_v],
        }
        if self.resistance_error_ohm:
            out["resistance_error_ohm"] = [t.to_dict() for t in self.resistance_error_ohm]
        out["provenance"] = self.provenance
        return out

    @classmethod
    def from_dict(cls, data: Any) -> ModelErrorTerm:
        """Inverse of ``to_dict``; ``ValueError`` naming what is wrong."""
        if not isinstance(data, dict):
            raise ValueError(f"must be an object, got {type(data).__name__}")
        keys = {"kind", "horizons_s", "model_error_v", "provenance"}
        missing = sorted(keys - set(data))
        if missing:
            raise ValueError(f"missing key {missing[0]!r}")
        extra = sorted(set(data) - keys - {"resistance_error_ohm"})
        if extra:
            raise ValueError(f"unknown key {extra[0]!r}")
        horizons = data["horizons_s"]
        if not isinstance(horizons, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in horizons
        ):
            raise ValueError("horizons_s must be a list of numbers [s]")
        return cls(
            kind=data["kind"],
            horizons_s=tuple(horizons),
            model_error_v=_tables(data, "model_error_v"),
            provenance=data["provenance"],
            resistance_error_ohm=(
                _tables(data, "resistance_error_ohm") if "resistance_error_ohm" in data else ()
            ),
        )

    def describe(self) -> str:
        """One line for ``check-config``: kind and the range of σ_model per horizon [mV]."""
        parts = []
        for k, (h, t) in enumerate(zip(self.horizons_s, self.model_error_v, strict=True)):
            lo, hi = float(t.values.min()) * 1e3, float(t.values.max()) * 1e3
            part = f"{h:g} s {lo:.0f}" + ("" if hi - lo < 0.5 else f"-{hi:.0f}") + " mV"
            if self.resistance_error_ohm:
                b = self.resistance_error_ohm[k].values
                blo, bhi = float(b.min()) * 1e3, float(b.max()) * 1e3
                part += f" + {blo:.1f}" + ("" if bhi - blo < 0.05 else f"-{bhi:.1f}") + " mV/A"
            parts.append(part)
        label = "calibrated on measured data" if self.kind == "calibrated" else (
            "A PRIORI (no measured data for this cell)"
        )
        return f"model error {label}: " + ", ".join(parts)


def _tables(data: dict[str, Any], key: str) -> tuple[Table2D, ...]:
    """The list of SoC × temperature tables under ``key``; ``ValueError`` naming the bad one."""
    tables = data[key]
    if not isinstance(tables, list):
        raise ValueError(f"{key} must be a list of tables")
    parsed = []
    for k, t in enumerate(tables):
        try:
            parsed.append(Table2D.from_dict(t))
        except ValueError as exc:
            raise ValueError(f"{key}[{k}]: {exc}") from None
    return tuple(parsed)
