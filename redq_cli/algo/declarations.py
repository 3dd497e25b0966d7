"""The declarations of `RunConfig`'s fields: each one's help, flags, group, parser and roles.

Every field of `RunConfig` is declared with `setting(...)`, which stores an
`OptionSpec` in the field's metadata. The Typer options of `redq train`,
`redq resume`'s overrides, `redq sweep`'s axes and pass-through options,
`redq bench`'s options, `--config` files and the resume and sweep field
lists are all generated from these specs (cli/typer_parameters.py makes the Typer
parameters, algo/options_to_config.py turns given options into a RunConfig), so an
option is defined once, here and beside its field. No torch, no Typer.

A new setting is a new RunConfig field declared with `setting(default,
resume=..., sweep=..., flags=(...), help=..., panel=...)`, plus its check in
validation.py and its use (the steps: docs/training.md, "Adding an option";
tests/test_adding_an_option.py follows them with a real field);
tests/test_options.py fails for a field without its roles, an option without
help and a default, or one missing from docs/training.md's table.
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import MISSING, dataclass, field
from typing import Any, Callable, Optional

from redq_cli.errors import ConfigError


class AtResume(enum.Enum):
    """What `redq resume` may do with a field."""

    FIXED = "fixed: it changes what is learned; resume refuses it and a sweep compares it"
    SAFE = (
        "safe to override at resume: it changes when things happen, or how the same update is computed "
        "(device, threads, compile, kernels: other rounding), never what is learned"
    )
    LABEL = "fixed, but only how the user named another field (env as typed: env_id and env_kwargs are compared)"


class InSweep(enum.Enum):
    """What `redq sweep` does with a field."""

    AXIS = "a grid axis: a comma list on the sweep's command line"
    OWN = "an option of the sweep itself, with a sweep's own meaning (--steps, --threads)"
    PASS = "a `redq train` option the sweep passes through to every run"
    NONE = "not settable from a sweep (no flag, or set by the preset)"


@dataclass(frozen=True)
class OptionSpec:
    """How one setting appears on the command line. `flags` empty: no option (config.json only)."""

    resume: AtResume
    sweep: InSweep
    help: str = ""
    flags: tuple[
        str, ...
    ] = ()  # click declarations, e.g. ("-N", "--n-critics") or ("--compile/--no-compile",)
    panel: str = ""  # the --help section the option is listed in
    # What --help shows as the default where the flag's own default is None ("not given": the value then
    # comes from the preset or the env). None: the field's default is the flag's default, shown as it is.
    default_text: Optional[str] = None
    parse: Optional[Callable[[Any, str], Any]] = (
        None  # (text or value, flag) -> field value; the flag takes text
    )
    multiple: bool = False  # a repeatable flag collecting a list (--env-kwarg)
    positional: bool = False  # a positional argument of `redq train` (ENV)
    bench: bool = False  # also an option of `redq bench` (what shapes the timed update)
    axis_help: str = ""  # InSweep.AXIS: help of the sweep's comma-list option
    axis_flag: str = (
        ""  # InSweep.AXIS: the sweep's flag where it differs from the field's (--seeds, --env)
    )
    # None is a value of this field, not "not given": what it stands for as the flag writes it (alpha: "auto",
    # learned). "": None means "not given" (the preset's or the field's own value).
    none_means: str = ""
    show: Optional[Callable[[Any], str]] = (
        None  # value -> the flag's text (parse's inverse), where str() is not it
    )
    # The algorithms the field applies to (empty: all): --print-config leaves it out for the others, and
    # validation.py may refuse a value there (--policy-delay) or, for old records' sake, let it be (ignored).
    only_for: tuple[str, ...] = ()

    @property
    def long_flag(self) -> str:
        """The first long flag (without its --no- half): the name errors, files and docs use."""
        longs = [flag.split("/")[0] for flag in self.flags if flag.startswith("--")]
        return longs[0] if longs else ""

    @property
    def takes_text(self) -> bool:
        return self.parse is not None

    def text(self, value: Any) -> Any:
        """A value as the flag's text where the field declares how (`show`), else the value itself."""
        return self.show(value) if self.show is not None else value

    def applies_to(self, algo: str) -> bool:
        return not self.only_for or algo in self.only_for


def setting(default: Any = MISSING, *, default_factory: Any = MISSING, **spec: Any) -> Any:
    """A dataclass field carrying its `OptionSpec` (keywords as OptionSpec's)."""
    metadata = {"option": OptionSpec(**spec)}
    if default_factory is not MISSING:
        return field(default_factory=default_factory, metadata=metadata)
    return field(default=default, metadata=metadata)


def spec_of(dataclass_field) -> Optional[OptionSpec]:
    return dataclass_field.metadata.get("option")


# ---------------------------------------------------------------------------- parsers (text -> value)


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
    """`key=value` strings (or a dict, as given) to a dict; values parsed as JSON scalars when possible."""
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


# ---------------------------------------------------------------------------- options that are not fields

# --hidden sets the widths of policy and critics alike; it is a shorthand, not a field of its own.
HIDDEN = OptionSpec(
    AtResume.FIXED,
    InSweep.PASS,
    flags=("--hidden",),
    panel="Networks",
    parse=parse_widths,
    bench=True,
    default_text="256,256; crossq: see --policy-hidden, --critic-hidden",
    help="Hidden layer widths of policy and critics alike, e.g. 256,256.",
)
HIDDEN_SETS = (
    "policy_hidden",
    "critic_hidden",
)  # where a --hidden value goes unless they are given
SHORTHANDS = {"hidden": HIDDEN}
