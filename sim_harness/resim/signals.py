"""The published signals of a controller: every signal of every frame it sends, decoded in bulk.

A signal's key is its DBC name (``DischargeCurrentLimit``, ``ActiveConstraint``,
``MotorCurrentLimitRL``); the DTI command frames, one per inverter node, add the inverter's name
(``Max_DC_Current_RL``). The frames' rolling ``Counter`` and ``Checksum`` are not compared (they
carry no value). Signals with a value table (reasons, status) are *enumerations*: they get a
from→to table instead of absolute differences.

Decoding is vectorised with numpy over all the ticks of a run, from the same bit layouts the
controller's compiled codec uses (:func:`controller.can_codec.field_layout`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from cantools.database.can import Message

from controller.can_codec import FieldLayout, field_layout
from controller.errors import ConfigError
from controller.runtime.controller import Controller

#: Frame-integrity signals, not compared.
UNCOMPARED_SIGNALS = frozenset({"Counter", "Checksum"})
#: Metric-name suffix of a DBC unit (unit-carrying names: ``max_abs_a``, ``max_abs_kw``).
_UNIT_SUFFIX = {"A": "a", "kW": "kw", "V": "v", "%": "pct", "degC": "c", "K": "k", "kWh": "kwh",
                "km": "km", "Wh/km": "wh_per_km", "laps": "laps", "s": "s", "rpm": "rpm"}
#: Metrics of every signal, and of numeric signals (with the unit suffix appended).
COMMON_METRICS = ("ticks_differ", "differ_fraction", "first_differ_s")
NUMERIC_METRICS = ("max_abs", "mean_abs", "mean_diff")


@dataclass(frozen=True)
class SignalSpec:
    """One published signal: where it is on the bus and how to decode it."""

    key: str
    message: str
    #: The signal's name in the DBC (the key without the inverter suffix).
    signal: str
    frame_id: int
    frame_length: int
    unit: str
    #: (raw value, name) of a value table; empty for a numeric signal.
    choices: tuple[tuple[int, str], ...]
    layout: FieldLayout


def unit_suffix(unit: str) -> str:
    """The metric-name suffix of a DBC unit (``"A"`` → ``"a"``; unknown units lower-cased)."""
    if unit in _UNIT_SUFFIX:
        return _UNIT_SUFFIX[unit]
    return re.sub(r"[^a-z0-9]+", "_", unit.lower().replace("/", "_per_")).strip("_")


def metric_names(unit: str, enumeration: bool) -> tuple[str, ...]:
    """The metrics a signal of this unit and kind has (what ``--fail-if`` accepts)."""
    if enumeration:
        return COMMON_METRICS
    suffix = unit_suffix(unit)
    return COMMON_METRICS + tuple(f"{m}_{suffix}" if suffix else m for m in NUMERIC_METRICS)


def _specs(message: Message, frame_id: int, suffix: str, source: str) -> list[SignalSpec]:
    if message.length > 8:
        raise ConfigError(f"{source}: output frame {message.name} is {message.length} bytes;"
                          " re-simulation decodes classic CAN frames (at most 8 bytes)")
    out = []
    for sg in message.signals:
        if sg.name in UNCOMPARED_SIGNALS:
            continue
        choices = tuple(sorted((int(k), str(v)) for k, v in (sg.choices or {}).items()))
        out.append(SignalSpec(f"{sg.name}{suffix}", message.name, sg.name, frame_id,
                              message.length,
                              sg.unit or "", choices, field_layout(message, sg)))
    return out


def published_signals(controller: Controller) -> list[SignalSpec]:
    """Every compared signal of the frames ``controller`` sends, in frame order."""
    out = controller.outputs
    src = controller.settings.source
    specs: list[SignalSpec] = []
    for frame in (out.power, out.motor, out.estimator, out.energy):
        specs += _specs(frame.message, frame.can_msg.arbitration_id, "", src)
    units = controller.settings.motor.units
    for frames, k in zip(out.inverter_frames, out.inverter_units, strict=True):
        for frame in frames:
            specs += _specs(frame.message, frame.can_msg.arbitration_id,
                            f"_{units[k].inverter}", src)
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise ConfigError(f"{src}: output signal names repeat across frames: {', '.join(dup)}")
    return specs


def decode_column(spec: SignalSpec, data: np.ndarray) -> np.ndarray:
    """Physical values (float64) of ``spec`` in every row of ``data`` (uint8, one frame a row)."""
    n, length = data.shape
    f = spec.layout
    wide = np.zeros((n, 8), dtype=np.uint8)
    if f.big_endian:  # the frame as one big-endian integer: right-align its bytes
        wide[:, 8 - length:] = data
        word = wide.view(">u8")[:, 0]
    else:
        wide[:, :length] = data
        word = wide.view("<u8")[:, 0]
    raw = ((word >> np.uint64(f.shift)) & np.uint64((1 << f.length) - 1)).astype(np.int64)
    if f.signed:
        raw = np.where(raw >= (1 << (f.length - 1)), raw - (1 << f.length), raw)
    # the same expression as the compiled decoder: raw * scale + offset
    return raw.astype(np.float64) * f.scale + f.offset
