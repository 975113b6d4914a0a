"""Build frozen dataclasses from TOML tables or JSON objects, strictly: every input file's one path.

An unknown key, a missing key, a wrong type or an out-of-range value raises :class:`ConfigError`
with one line naming the file, the dotted key and what was expected. Ranges come from field
metadata (``field(metadata=bounds(min=0.0))``). A field whose type has a ``from_dict`` class
method (a lookup table, for instance) is parsed by it; its ``ValueError`` becomes the one line.
Versioned files carry ``format_version`` (:func:`check_format_version`).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

from controller.errors import ConfigError, InputError

T = TypeVar("T")


def bounds(
    min: float | None = None,
    max: float | None = None,
    *,
    min_exclusive: bool = False,
    choices: tuple[Any, ...] | None = None,
    nonempty: bool = False,
) -> dict[str, Any]:
    """Field metadata declaring the valid range (SI units), the allowed values of a setting, or
    that a string must not be empty."""
    return {
        "min": min,
        "max": max,
        "min_exclusive": min_exclusive,
        "choices": choices,
        "nonempty": nonempty,
    }


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin in (list, tuple):
        args = get_args(tp)
        return f"array of {_type_name(args[0])}" if args else "array"
    if origin is dict:
        return "table"
    if dataclasses.is_dataclass(tp):
        return "table"
    return {float: "number", int: "integer", str: "string", bool: "boolean"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _convert(value: Any, tp: Any, key: str, source: str) -> Any:
    if tp is Any:
        return value
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        last_error: ConfigError | None = None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key, source)
            except ConfigError as exc:
                last_error = exc
        assert last_error is not None
        raise last_error
    if isinstance(tp, type) and hasattr(tp, "from_dict"):
        try:
            return tp.from_dict(value)
        except (TypeError, ValueError) as exc:
            detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(f"{source}: key '{key}': {detail}") from None
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: key '{key}' must be a table, got {type(value).__name__}")
        return build(tp, value, source, key)
    if origin is tuple:
        (item_tp, *_rest) = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{source}: key '{key}' must be an array of {_type_name(item_tp)}")
        return tuple(_convert(v, item_tp, f"{key}[{i}]", source) for i, v in enumerate(value))
    if origin is dict:
        _key_tp, item_tp = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: key '{key}' must be a table")
        return {k: _convert(v, item_tp, f"{key}.{k}", source) for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(
                f"{source}: key '{key}' must be a number, got {type(value).__name__} {value!r}"
            )
        if not math.isfinite(float(value)):
            raise ConfigError(f"{source}: key '{key}' must be a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(
                f"{source}: key '{key}' must be an integer, got {type(value).__name__} {value!r}"
            )
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: key '{key}' must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(
                f"{source}: key '{key}' must be a string, got {type(value).__name__} {value!r}"
            )
        return value
    raise TypeError(f"unsupported settings type {tp!r} for {key}")  # programming error


def _check_bounds(value: Any, meta: typing.Mapping[str, Any], key: str, source: str) -> None:
    if not meta:
        return
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(
            f"{source}: key '{key}' must be one of {', '.join(map(str, choices))}, got {value!r}"
        )
    if meta.get("nonempty") and isinstance(value, str) and not value.strip():
        raise ConfigError(f"{source}: key '{key}' must be a non-empty string")
    items = value if isinstance(value, tuple) else (value,)
    lo, hi = meta.get("min"), meta.get("max")
    for item in items:
        if not isinstance(item, int | float) or isinstance(item, bool):
            continue
        if lo is not None and (item < lo or (meta.get("min_exclusive") and item == lo)):
            rel = ">" if meta.get("min_exclusive") else ">="
            raise ConfigError(f"{source}: key '{key}' must be {rel} {lo}, got {item}")
        if hi is not None and item > hi:
            raise ConfigError(f"{source}: key '{key}' must be <= {hi}, got {item}")


def build(cls: type[T], table: dict[str, Any], source: str, prefix: str = "") -> T:
    """Create ``cls`` (a dataclass) from a TOML table, validating every key."""
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    dotted = (prefix + ".") if prefix else ""
    for name in table:
        if name not in fields:
            expected = ", ".join(sorted(fields))
            raise ConfigError(
                f"{source}: unknown key '{dotted}{name}' (expected one of: {expected})"
            )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = dotted + name
        if name not in table:
            has_default = (
                f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            )
            if not has_default:
                raise ConfigError(
                    f"{source}: missing key '{key}' (expected {_type_name(hints[name])})"
                )
            continue
        value = _convert(table[name], hints[name], key, source)
        _check_bounds(value, f.metadata, key, source)
        kwargs[name] = value
    return cls(**kwargs)


#: The version key of every versioned input file (cell, motor and vehicle parameter files).
VERSION_KEY = "format_version"
#: Its old name in motor thermal files, still read (with a note on stderr).
LEGACY_VERSION_KEY = "format"


def check_format_version(
    data: dict[str, Any], source: str, expected: int, legacy: tuple[Any, ...] = ()
) -> dict[str, Any]:
    """``data`` without its version key, after checking ``format_version == expected``.

    A file with the old key ``format`` (its value ``expected`` or one of ``legacy``) is read as
    ``format_version = expected``, with a one-line note on stderr asking to rename the key.
    """
    rest = dict(data)
    if VERSION_KEY not in rest and LEGACY_VERSION_KEY in rest:
        old = rest.pop(LEGACY_VERSION_KEY)
        if old != expected and old not in legacy:
            raise ConfigError(
                f"{source}: key '{LEGACY_VERSION_KEY}' = {old!r} is not a supported version "
                f"(expected {VERSION_KEY} = {expected})"
            )
        print(
            f"{source}: note: key '{LEGACY_VERSION_KEY}' = {old!r} read as "
            f"{VERSION_KEY} = {expected} (rename the key)",
            file=sys.stderr,
        )
        return rest
    if VERSION_KEY not in rest:
        raise ConfigError(f"{source}: missing key '{VERSION_KEY}' (expected {expected})")
    version = rest.pop(VERSION_KEY)
    if isinstance(version, bool) or version != expected:
        raise ConfigError(
            f"{source}: key '{VERSION_KEY}' = {version!r} is not supported (expected {expected})"
        )
    return rest


def build_file(
    cls: type[T],
    data: Any,
    source: str,
    version: int,
    legacy: tuple[Any, ...] = (),
    error: type[InputError] = ConfigError,
) -> T:
    """Check the version of a parsed file and build ``cls`` from the rest; ``error`` is raised."""
    try:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: expected a table/object, got {type(data).__name__}")
        return build(cls, check_format_version(data, source, version, legacy), source)
    except ConfigError as exc:
        if error is ConfigError:
            raise
        raise error(str(exc)) from None
    except (InputError, ValueError) as exc:  # a check across fields in ``cls.__post_init__``
        raise error(f"{source}: {str(exc).splitlines()[0]}") from None
