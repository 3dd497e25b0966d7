"""The one vocabulary of value checks: what counts as an integer, a number, a step, for every
reader.

Command-line options, TOML option files, config.json, meta.json, status.json and the Python API all
check their values with these, so one rule holds everywhere:

- a bool is not an integer or a number (JSON/TOML `true` is not 1);
- text is a number only when written in ASCII (`int('²')` and `int('٣')` would accept other digits)
  and of a sane length (a 5000-digit integer is damage, not data);
- a float that is meant as an integer (300.5 steps) is refused, not truncated.

`need_*` raise ValueError with the reason (the record parsers turn it into a damaged record; config
readers pass ConfigError as the `error`); the `is_*` predicates and `of_type` answer without
raising. Nothing here imports anything of the project.
"""

from __future__ import annotations

import math
import os
import re
import typing
from collections.abc import Iterable as IterableABC
from typing import Any, Callable, Optional, Union

# Digits of an integer written as text: ASCII only, at most 30 of them (no counter of ours needs
# more).
INT_TEXT_RE = re.compile(r"[+-]?[0-9]{1,30}")
FLOAT_TEXT_RE = re.compile(
    r"[+-]?(?:(?:[0-9]{1,40}\.?[0-9]{0,40}|\.[0-9]{1,40})(?:[eE][+-]?[0-9]{1,4})?|inf|infinity|nan)",
    re.IGNORECASE,
)
STEP_TEXT_RE = re.compile(r"[0-9]{1,19}")


def is_integer(value: Any) -> bool:
    """An int that is not a bool: the one place the rule "a bool is not an integer" is written."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An int or a float that is not a bool."""
    return is_integer(value) or isinstance(value, float)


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


def need(condition: bool, message: str, error: type[Exception] = ValueError) -> None:
    """`error(message)` unless `condition`: the step every `need_*` check and the config rules are
    made of."""
    if not condition:
        raise error(message)


def need_int(value: Any, name: str, minimum: Optional[int] = 0) -> int:
    need(is_integer(value), f"{name} must be an integer, got {value!r}")
    need(minimum is None or value >= minimum, f"{name} must be >= {minimum}, got {value}")
    return value


def need_float(
    value: Any, name: str, minimum: Optional[float] = None, finite: bool = True
) -> float:
    need(is_number(value), f"{name} must be a number, got {value!r}")
    need(not finite or math.isfinite(value), f"{name} must be finite, got {value!r}")
    need(minimum is None or value >= minimum, f"{name} must be >= {minimum}, got {value}")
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
    """An integer argument of a command or API call (episodes, max steps, ...), for a one-line
    message."""
    need(is_integer(value), f"{name} must be an integer, got {value!r}")
    need(value >= minimum, f"{name} must be at least {minimum}, got {value}")
    return value


# The scalar types a value is checked against, with the words a message names them by.
SCALARS: dict[Any, tuple[Callable[[Any], bool], str]] = {
    bool: (lambda v: isinstance(v, bool), "true or false"),
    int: (is_integer, "an integer"),
    float: (is_number, "a number"),
    str: (lambda v: isinstance(v, str), "a string"),
}


def of_type(value: Any, hint: Any) -> tuple[bool, Any]:
    """Whether `value` is of the annotated type `hint`, by the rules above, and the value as that
    type holds it (an int as a float for `float`, a JSON list as a tuple for `tuple[...]`).

    `hint` may be Any, Optional/Union, None, bool, int, float, str, tuple[X, ...] or tuple[X, Y],
    dict (string keys), os.PathLike, Iterable (of paths: not a string) or a class. config.json,
    option files, RunConfig fields set from the Python API and the API's own arguments are all
    checked by it.
    """
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True, value
    if origin is Union:
        for arg in args:
            ok, held = of_type(value, arg)
            if ok:
                return True, held
        return False, value
    if hint is type(None):
        return value is None, value
    if hint in SCALARS:
        ok = SCALARS[hint][0](value)
        return ok, float(value) if ok and hint is float else value
    if origin is tuple:  # tuple[int, ...] or tuple[float, float]; JSON stores it as a list
        kinds = (
            [args[0]] * len(value)
            if len(args) == 2 and args[1] is Ellipsis and isinstance(value, (list, tuple))
            else list(args)
        )
        held = (
            [of_type(v, kind) for v, kind in zip(value, kinds)]
            if isinstance(value, (list, tuple))
            else []
        )
        ok = (
            isinstance(value, (list, tuple))
            and len(kinds) == len(value)
            and all(k for k, _ in held)
        )
        return ok, tuple(v for _, v in held) if ok else value
    if origin is dict or hint is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value), value
    if origin is os.PathLike:
        return isinstance(value, os.PathLike), value
    if origin is IterableABC:
        return isinstance(value, IterableABC) and not isinstance(value, (str, bytes)), value
    return (isinstance(value, origin or hint) if isinstance(origin or hint, type) else True), value


def conforms(value: Any, hint: Any) -> bool:
    """`value` is of the annotated type `hint` (`of_type`): the Python API checks its arguments with
    this."""
    return of_type(value, hint)[0]


def need_type(value: Any, hint: Any, name: str, error: type[Exception] = ValueError) -> Any:
    """`value` as the type `hint` holds it (`of_type`), else `error`: "<name> must be <type>, got
    <value>"."""
    ok, held = of_type(value, hint)
    if not ok:  # the message only when it is needed: a 10,000-run sweep checks 360,000 fields
        need(ok, f"{name} must be {type_name(hint)}, got {value!r}", error)
    return held


def type_name(hint: Any) -> str:
    """The words a message names a record's type by (config.json, option files: JSON and TOML
    spelling)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Union:
        return " or ".join(type_name(a) for a in args if a is not type(None))
    if origin is tuple:
        return (
            "a list of integers"
            if args[-1] is Ellipsis and args[0] is int
            else f"a list of {len(args)} numbers"
        )
    return SCALARS[hint][1] if hint in SCALARS else "an object"


def described(hint: Any) -> str:
    """The words an API message names an argument's type by (Python spelling: True or False, None, a
    path)."""
    if typing.get_origin(hint) is Union:
        return " or ".join(described(a) for a in typing.get_args(hint))
    if hint is bool:
        return "True or False"
    if hint is type(None):
        return "None"
    if hint in SCALARS:
        return SCALARS[hint][1]
    origin = typing.get_origin(hint) or hint
    return {
        os.PathLike: "a path",
        IterableABC: "a list of paths",
        dict: "a dict with string keys",
    }.get(origin, getattr(origin, "__name__", str(hint)))
