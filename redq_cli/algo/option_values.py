"""How a setting's text becomes its value: the parsers of the fields that take text, and what None
means where it is a value. No torch, no Typer: the API, sweeps and bench parse options here too."""

from __future__ import annotations

import json
import math
from typing import Any, Callable, Optional

from redq_cli.errors import ConfigError


def parse_widths(text: Any, flag: str = "--hidden") -> Optional[tuple[int, ...]]:
    """'256,256', '256x256', [256, 256] or (256, 256) -> (256, 256); None stays None (not given)."""
    if text is None:
        return None
    if isinstance(text, (list, tuple)):
        text = ",".join(str(width) for width in text)
    try:
        return tuple(int(x) for x in str(text).replace("x", ",").split(",") if x.strip())
    except ValueError:
        raise ConfigError(
            f"{flag} expects comma-separated widths like 256,256, got {text!r}"
        ) from None


def parse_alpha(text: Any, flag: str = "--alpha") -> Optional[float]:
    """'auto' -> None (learned); a number -> that fixed temperature (> 0)."""
    if text is None:
        return None
    if isinstance(text, str) and text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{flag} must be a positive number or 'auto', got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{flag} must be a positive number or 'auto', got {text!r}")
    return value


def parse_env_kwargs(pairs: Any, flag: str = "--env-kwarg") -> dict[str, Any]:
    """`key=value` strings (or a dict, as given) to a dict; values parsed as JSON scalars when
    possible."""
    if isinstance(pairs, dict):
        return dict(pairs)
    out: dict[str, Any] = {}
    for pair in pairs or ():
        key, sep, raw = str(pair).partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} expects key=value, got {pair!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out[key.strip()] = value
    return out


def format_alpha(alpha: Optional[float]) -> str:
    return "auto" if alpha is None else f"{alpha:g}"


# The settings whose flag takes text that a parser turns into the value (text or value -> value).
PARSERS: dict[str, Callable[[Any, str], Any]] = {
    "env_kwargs": parse_env_kwargs,
    "alpha": parse_alpha,
    "policy_hidden": parse_widths,
    "critic_hidden": parse_widths,
    "hidden": parse_widths,
}
# A value as its flag writes it, where str() is not it (the parsers' inverse).
SHOWN: dict[str, Callable[[Any], str]] = {"alpha": format_alpha}
# Fields where None is a value, not "not given": what it stands for as the flag writes it
# (alpha: auto, learned). Elsewhere None means "not given": the preset's or the field's own value.
NONE_MEANS = {"alpha": "auto"}
# Fields that apply to some algorithms only: --print-config leaves them out for the others, and
# validation.py may refuse a value there (--policy-delay) or, for old records' sake, let it be.
ONLY_FOR = {"policy_delay": ("crossq",), "renorm_warmup": ("crossq",)}
# --hidden sets the widths of policy and critics alike: a shorthand, not a field of its own.
HIDDEN_SETS = ("policy_hidden", "critic_hidden")
SHORTHANDS = {"hidden": HIDDEN_SETS}


def parse(name: str, value: Any, flag: str) -> Any:
    """`value` (the flag's text, or a value) as setting `name`'s value; None stays None."""
    parser = PARSERS.get(name)
    return parser(value, flag) if parser is not None and value is not None else value


def shown(name: str, value: Any) -> Any:
    """A value as the flag's text where the setting declares how, else the value itself."""
    return SHOWN[name](value) if name in SHOWN else value


def applies_to(name: str, algo: str) -> bool:
    return name not in ONLY_FOR or algo in ONLY_FOR[name]
