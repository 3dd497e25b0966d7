"""Typer parameters made from the flag table (cli/flags.py), so each option is declared once.

`with_options(parameters)` puts generated parameters into a command function's signature (its
`**settings` receives them); the functions below make the parameters of `redq train`, `redq
resume`'s overrides, `redq sweep`'s axes and `redq bench`. Every option's help ends in
`[default: ...]`. `PanelledCommand` lists options under their help group.
"""

from __future__ import annotations

import dataclasses
import inspect
import typing
from typing import Any, Callable, List, Optional

import typer

from redq_cli.algo.config import field_default
from redq_cli.algo.field_roles import RESUME_SAFE_FIELDS
from redq_cli.algo.option_values import SHORTHANDS
from redq_cli.cli.flags import (
    AXIS_FIELDS,
    HINTS,
    OPTIONS,
    PANELS,
    Flag,
    is_flag,
    passthrough_names,
    shown,
    shown_default,
)
from redq_cli.cli.help_style import StyledCommand
from redq_cli.sweep.axes import AXIS_SPECS

__all__ = ["passthrough_names", "shown"]


def with_default(text: str, default: str) -> str:
    return f"{text} [default: {default}]"


def _flag_type(name: str, spec: Flag) -> Any:
    """The type click parses the flag as: text where the field has its own parser, else the
    field's type."""
    if spec.multiple:
        return List[str]
    if spec.takes_text:
        return str
    hint = HINTS[name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if typing.get_origin(hint) is typing.Union else hint


def _parameter(name: str, annotation: Any, info: Any) -> inspect.Parameter:
    return inspect.Parameter(
        name, inspect.Parameter.KEYWORD_ONLY, default=info, annotation=annotation
    )


def _spec(name: str) -> Flag:
    return OPTIONS[name]


def train_parameter(name: str, default: Any = dataclasses.MISSING) -> inspect.Parameter:
    """The `redq train` option (or argument) of a field or shorthand; `default` replaces train's
    own."""
    spec = _spec(name)
    if default is dataclasses.MISSING:
        if spec.multiple:
            default = []
        elif spec.default_text is not None or name in SHORTHANDS:
            default = None  # not given: the preset's or the env's value
        else:
            default = field_default(name)
    text = with_default(spec.help, shown_default(name, default))
    kind = _flag_type(name, spec)
    annotation = Optional[kind] if default is None else kind
    if spec.positional:
        return _parameter(
            name, annotation, typer.Argument(default, help=text, rich_help_panel=spec.panel)
        )
    return _parameter(
        name, annotation, typer.Option(default, *spec.flags, help=text, rich_help_panel=spec.panel)
    )


def _in_help_order(names: list[str]) -> list[str]:
    """ENV first (the positional argument), then the shorthands (--hidden), then the fields in
    order."""
    return sorted(names, key=lambda name: (not _spec(name).positional, name not in SHORTHANDS))


def train_parameters() -> list[inspect.Parameter]:
    """Every field with a flag, and the shorthands."""
    names = [name for name in OPTIONS if is_flag(name)]
    return [train_parameter(name) for name in _in_help_order(names)]


def resume_parameters() -> list[inspect.Parameter]:
    """The fields `redq resume` may change (RESUME_SAFE_FIELDS with a flag), each defaulting to the
    saved value."""
    out = []
    for name in RESUME_SAFE_FIELDS:
        spec = _spec(name)
        if spec.flags:
            option = typer.Option(
                None,
                *spec.flags,
                help=with_default(spec.help, "as saved"),
                rich_help_panel=spec.panel,
            )
            out.append(_parameter(name, Optional[_flag_type(name, spec)], option))
    return out


def bench_parameters(**defaults: Any) -> list[inspect.Parameter]:
    """The options that shape `redq bench`'s timed update (BENCH_SETTINGS), with bench's own
    defaults."""
    from redq_cli.algo.options_to_config import BENCH_SETTINGS

    names = _in_help_order([name for name in OPTIONS if name in BENCH_SETTINGS])
    return [train_parameter(name, defaults.get(name, dataclasses.MISSING)) for name in names]


def axis_option_name(name: str) -> str:
    """The sweep's parameter name for a grid axis: seed -> seeds (its flag --seeds), the others
    unchanged."""
    flag = AXIS_SPECS[name][0].long_flag
    same = flag == _spec(name).long_flag or _spec(name).positional
    return name if same else flag[2:].replace("-", "_")


def sweep_axis_parameters() -> list[inspect.Parameter]:
    """One comma-list option per grid axis (sweep/axes.py), e.g. -N 5,10 or --seeds 0-3."""
    out = []
    for name in AXIS_FIELDS:
        axis = AXIS_SPECS[name][0]
        option = typer.Option(
            None,
            *axis.flags,
            help=with_default(axis.help, shown_default(name, field_default(name))),
            rich_help_panel="Grid",
        )
        out.append(_parameter(axis_option_name(name), Optional[str], option))
    return out


def with_options(parameters: list[inspect.Parameter]) -> Callable:
    """Give a command function these keyword parameters (received by its **settings) after its
    own."""

    def decorate(fn: Callable) -> Callable:
        signature = inspect.signature(fn)
        own = [
            p for p in signature.parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD
        ]
        positional = [p for p in own if p.kind is not inspect.Parameter.KEYWORD_ONLY]
        keyword = [p for p in own if p.kind is inspect.Parameter.KEYWORD_ONLY]
        fn.__signature__ = signature.replace(parameters=[*positional, *parameters, *keyword])
        return fn

    return decorate


class PanelledCommand(StyledCommand):
    """Plain-text --help with the options listed under their group (`rich_help_panel`) in PANELS
    order."""

    def format_options(self, ctx, formatter) -> None:
        args, groups = [], {}
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                args.append(record)
            else:
                groups.setdefault(getattr(param, "rich_help_panel", None) or "Options", []).append(
                    record
                )
        if args:
            with formatter.section("Arguments"):
                formatter.write_dl(args)
        order = [*PANELS, *sorted(set(groups) - set(PANELS) - {"Options"}), "Options"]
        for panel in order:
            if panel in groups:
                with formatter.section(panel):
                    formatter.write_dl(groups[panel])
