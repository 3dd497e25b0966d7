"""The one vocabulary of value checks: what counts as an integer, a number, a step, for every reader.

Command-line options, TOML option files, config.json, meta.json, status.json and the Python API all
check their values with these, so one rule holds everywhere:

- a bool is not an integer or a number (JSON/TOML `true` is not 1);
- text is a number only when written in ASCII (`int('²')` and `int('٣')` would accept other digits)
  and of a sane length (a 5000-digit integer is damage, not data);
- a float that is meant as an integer (300.5 steps) is refused, not truncated.

`need_*` raise ValueError with the reason (the record parsers turn it into a damaged record); the
`is_*` predicates answer without raising. Nothing here imports anything of the project.
"""

from __future__ import annotations

import math
import os
import re
import typing
from collections.abc import Iterable as IterableABC
from typing import Any, Optional, Union

# Digits of an integer written as text: ASCII only, at most 30 of them (no counter of ours needs more).
INT_TEXT_RE = re.compile(r"[+-]?[0-9]{1,30}")
FLOAT_TEXT_RE = re.compile(r"[+-]?(?:(?:[0-9]{1,40}\.?[0-9]{0,40}|\.[0-9]{1,40})(?:[eE][+-]?[0-9]{1,4})?|inf|infinity|nan)",
                           re.IGNORECASE)
STEP_TEXT_RE = re.compile(r"[0-9]{1,19}")


def is_integer(value: Any) -> bool:
    """An int that is not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An int or a float that is not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def is_step_text(text: Any) -> bool:
    """A checkpoint step written as ASCII digits ('20000'), as --checkpoint and the API take it."""
    return isinstance(text, str) and STEP_TEXT_RE.fullmatch(text) is not None


def int_from_text(text: str) -> Optional[int]:
    """The integer `text` writes in ASCII digits (optional sign, surrounding spaces), else None."""
    text = text.strip()
    return int(text) if INT_TEXT_RE.fullmatch(text) else None


def float_from_text(text: str) -> Optional[float]:
    """The number `text` writes in ASCII (decimal, exponent, inf, nan), else None."""
    text = text.strip()
    return float(text) if FLOAT_TEXT_RE.fullmatch(text) else None


def need_int(value: Any, name: str, minimum: Optional[int] = 0) -> int:
    if not is_integer(value):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def need_float(value: Any, name: str, minimum: Optional[float] = None, finite: bool = True) -> float:
    if not is_number(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if finite and not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return float(value)


def need_optional_float(value: Any, name: str) -> Optional[float]:
    return None if value is None else need_float(value, name)


def need_str(value: Any, name: str) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{name} must be a string, got {value!r}")
    return value


def need_dict(value: Any, name: str) -> dict[str, Any]:
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise ValueError(f"{name} must be an object with string keys, got {type(value).__name__}")
    return value


def need_list(value: Any, name: str) -> list[Any]:
    if not isinstance(value, list):
        raise ValueError(f"{name} must be a list, got {type(value).__name__}")
    return value


def need_keys(data: Any, required: set[str], optional: set[str], what: str) -> dict[str, Any]:
    data = need_dict(data, what)
    missing = required - set(data)
    unknown = set(data) - required - optional
    if missing:
        raise ValueError(f"missing key(s) {', '.join(sorted(missing))}")
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(sorted(unknown))}")
    return data


def need_count(value: Any, name: str, minimum: int = 1) -> int:
    """An integer argument of a command or API call (episodes, max steps, ...), for a one-line message."""
    if not is_integer(value):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return value


def conforms(value: Any, hint: Any) -> bool:
    """`value` is of the annotated type `hint` (Optional, Union, int, float, bool, str, PathLike, Iterable,
    dict, a class), by the rules above: the Python API checks its arguments with this."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True
    if origin is Union:
        return any(conforms(value, a) for a in args)
    if hint is type(None):
        return value is None
    checks = {bool: lambda v: isinstance(v, bool), int: is_integer, float: is_number, str: lambda v: isinstance(v, str)}
    if hint in checks:
        return checks[hint](value)
    if origin is os.PathLike:
        return isinstance(value, os.PathLike)
    if origin is IterableABC:
        return isinstance(value, IterableABC) and not isinstance(value, (str, bytes))
    if origin is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value)
    return isinstance(value, origin or hint) if isinstance(origin or hint, type) else True


def described(hint: Any) -> str:
    if typing.get_origin(hint) is Union:
        return " or ".join(described(a) for a in typing.get_args(hint))
    names = {bool: "True or False", int: "an integer", float: "a number", str: "a string", type(None): "None"}
    if hint in names:
        return names[hint]
    origin = typing.get_origin(hint) or hint
    return {os.PathLike: "a path", IterableABC: "a list of paths", dict: "a dict with string keys"}.get(
        origin, getattr(origin, "__name__", str(hint)))
