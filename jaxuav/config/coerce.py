"""Typed coercion of one config value, with an error that names its key and what is allowed.

msgspec does the conversion (strict: no strings as numbers, no booleans as integers); this
module words its refusals for people and adds what msgspec does not check: finiteness, and
integral floats accepted as integers (TOML writes `1e6` as a float).
"""

from __future__ import annotations

import math
import types
import typing
from typing import Any, Literal

import msgspec

_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def describe(hint: Any) -> str:
    """What a type hint allows, in words: "an integer or 'auto'", "one of lstm, gru"."""
    origin = typing.get_origin(hint)
    if origin is Literal:
        return "one of " + ", ".join(map(str, typing.get_args(hint)))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(", ".join(map(repr, typing.get_args(o)))
                           if typing.get_origin(o) is Literal else describe(o)
                           for o in typing.get_args(hint))
    if origin is tuple:
        return "a list of numbers"
    return _NAMES.get(hint, getattr(hint, "__name__", str(hint)))


def coerce(key: str, value: Any, hint: Any) -> tuple[Any, str | None]:
    """(value as `hint`, None), or (value, the problem) when it cannot be one."""
    if isinstance(value, float) and value.is_integer() and _allows(hint, int) \
            and not _allows(hint, float):
        value = int(value)
    try:
        converted = msgspec.convert(value, hint, strict=True)
    except msgspec.ValidationError:
        if typing.get_origin(hint) is Literal:
            return value, (f"{key}: {value!r} is not allowed; choose one of "
                           f"{', '.join(map(str, typing.get_args(hint)))}")
        return value, f"{key}: expected {describe(hint)}, got {value!r}"
    numbers = converted if isinstance(converted, tuple) else (converted,)
    if any(isinstance(x, float) and not math.isfinite(x) for x in numbers):
        what = "every entry must be" if isinstance(converted, tuple) else "must be"
        return value, f"{key}: {what} a finite number, got {value!r}"
    return converted, None


def _allows(hint: Any, kind: type) -> bool:
    if hint is kind:
        return True
    return typing.get_origin(hint) in (typing.Union, types.UnionType) and kind in \
        typing.get_args(hint)


def param_hint(default: Any) -> Any:
    """The type a params field takes, from its default: tuple[float, ...] for tuples and
    arrays, else the default's own type (int, float, bool)."""
    if isinstance(default, tuple) or hasattr(default, "shape"):
        return tuple[float, ...]
    if isinstance(default, bool):
        return bool
    if isinstance(default, int):
        return int
    return float if isinstance(default, float) else type(default)


def param_size(default: Any) -> int | None:
    """Entries a tuple or array params field must have (None for scalars)."""
    if isinstance(default, tuple):
        return len(default)
    shape = getattr(default, "shape", None)
    return None if shape is None else (shape[0] if shape else 1)
