"""Measurement chain of a tester: the current-to-voltage sampling skew of a data set's records.

The Panasonic 18650PF tester logs current and voltage with a small skew: at a current step the
logged voltage reflects the current of about a third of a sample period earlier (single-sample
spikes of ≈ R0·ΔI at every big step). The skew is identified from the HPPC pulse edges only
(:mod:`sim_harness.identify.skew`) and stored with its provenance in the cell parameter file::

    "provenance": {..., "measurement_chain": {"dataset": "panasonic-18650pf",
                                              "current_delay_s": 0.035, "method": ..., ...}}

It is a property of the tester, not of the cell: it is applied to records of that data set only
(``CellRecord.dataset``, set when the file is registered), never to other data (e.g. a generic
CSV from another tester). Applying it delays the logged current by ``current_delay_s``:

    i_used(t_k) = i(t_k − δ)        (linear interpolation in time between logged samples)

No sample is dropped or masked.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from controller.errors import DataError
from sim_harness.datasets.loaders import CellRecord

PROVENANCE_KEY = "measurement_chain"


@dataclass(frozen=True)
class MeasurementChain:
    """Tester sampling skew of one data set: the current is delayed by ``current_delay_s`` [s]."""

    dataset: str
    current_delay_s: float

    def to_dict(self) -> dict[str, Any]:
        """The keys stored under ``provenance.measurement_chain`` (besides method/residuals)."""
        return {"dataset": self.dataset, "current_delay_s": self.current_delay_s}


def delayed_current(time_s: np.ndarray, current_a: np.ndarray, delay_s: float) -> np.ndarray:
    """``current_a`` delayed by ``delay_s`` [s]: i(t − δ), linear in time, held at the ends."""
    if delay_s == 0.0:
        return current_a
    return np.asarray(np.interp(time_s - delay_s, time_s, current_a))


def chain_of(provenance: dict[str, Any]) -> MeasurementChain | None:
    """The measurement chain stored in a parameter file's provenance (None when absent)."""
    entry = provenance.get(PROVENANCE_KEY)
    if entry is None:
        return None
    try:
        dataset = entry["dataset"]
        delay = entry["current_delay_s"]
    except (KeyError, TypeError):
        raise DataError(
            f"provenance.{PROVENANCE_KEY} must hold 'dataset' and 'current_delay_s'"
        ) from None
    if (
        not isinstance(dataset, str)
        or isinstance(delay, bool)
        or not isinstance(delay, int | float)
    ):
        raise DataError(
            f"provenance.{PROVENANCE_KEY}: 'dataset' must be a string and 'current_delay_s' a "
            f"number, got {dataset!r} and {delay!r}"
        )
    if not abs(float(delay)) < 1.0:
        raise DataError(f"provenance.{PROVENANCE_KEY}.current_delay_s implausible: {delay!r} s")
    return MeasurementChain(dataset=dataset, current_delay_s=float(delay))


def applies_to(chain: MeasurementChain | None, record: CellRecord) -> bool:
    """True when ``chain`` is the tester of ``record`` (same registered data set)."""
    return chain is not None and record.dataset is not None and record.dataset == chain.dataset


def apply_chain(record: CellRecord, chain: MeasurementChain | None) -> CellRecord:
    """``record`` with its current delayed by the chain's skew when the chain applies to it."""
    if chain is None or not applies_to(chain, record):
        return record
    current = delayed_current(record.time_s, record.current_a, chain.current_delay_s)
    return replace(record, current_a=current)
