"""The options of one ``zenoh`` bus as one typed, validated object.

Every option is a ``can.Bus(...)`` keyword argument, so it may also come from python-can's config
(a config file section, ``CAN_CONFIG``, ``--bus-kwargs``) as a string: ``"true"``, ``"16384"``.
The field list below is the only place the options are named; ``docs/zenoh.md`` explains them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from controller.transport.zenoh_session import ZenohConfigError, ZenohOptions, as_bool, as_number

DEFAULT_KEY_PREFIX = "powerctl/can"
CONGESTION_CONTROLS = ("block", "drop")


def _limits(lo: float, hi: float) -> dict[str, tuple[float, float]]:
    return {"limits": (lo, hi)}


@dataclass(frozen=True)
class ZenohBusOptions:
    """Options of a ``ZenohBus`` (SI units: seconds, frames); ``link`` says how it connects."""

    key_prefix: str = DEFAULT_KEY_PREFIX
    receive_own_messages: bool = False
    rx_queue_size: int = field(default=16384, metadata=_limits(1, 10_000_000))
    tx_queue_size: int = field(default=4096, metadata=_limits(1, 10_000_000))
    preserve_timestamps: bool = False
    congestion_control: str = field(default="block", metadata={"choices": CONGESTION_CONTROLS})
    express: bool = False
    shutdown_flush_s: float = field(default=2.0, metadata=_limits(0.0, 600.0))
    fd: bool = False
    link: ZenohOptions = field(default_factory=ZenohOptions)

    @classmethod
    def split_kwargs(cls, kwargs: dict[str, Any]) -> tuple[ZenohBusOptions, dict[str, Any]]:
        """This bus's options from python-can kwargs, and the kwargs left for ``BusABC``."""
        rest = dict(kwargs)
        own: dict[str, Any] = {}
        for f in fields(cls):
            if f.name != "link" and f.name in rest:
                own[f.name] = _parse(f.name, str(f.type), f.metadata, rest.pop(f.name))
        link_names = {f.name for f in fields(ZenohOptions)}
        link = ZenohOptions.from_kwargs(**{k: rest.pop(k) for k in list(rest) if k in link_names})
        return cls(link=link, **own), rest


def _parse(name: str, type_name: str, metadata: Any, value: Any) -> Any:
    """One option value, converted to its field's type and checked against its limits."""
    if type_name == "bool":
        return as_bool(value, name)
    if type_name in ("int", "float"):
        lo, hi = metadata["limits"]
        number = as_number(value, name, lo, hi)
        if type_name == "int":
            if number != int(number):
                raise ZenohConfigError(
                    f"zenoh bus option {name}: expected an integer, got {value!r}"
                )
            return int(number)
        return number
    text = str(value)
    choices = metadata.get("choices")
    if choices is not None and text not in choices:
        raise ZenohConfigError(
            f"zenoh bus option {name}: expected one of {', '.join(choices)}, got {value!r}"
        )
    return text
