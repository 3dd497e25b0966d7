"""One usage style for every command's `--help`, whichever module declares the command.

Typer writes a required argument as `{run}`, an optional one as `[run]` and one with a metavar as
given (`[RUN]...`). `StyledCommand` writes them all as click writes a group's `COMMAND [ARGS]...`:
the name in capitals, in brackets when it may be left out, `...` when it may be repeated
(`redq resume [OPTIONS] RUN`, `redq eval [OPTIONS] [RUN]`, `redq plot [OPTIONS] RUNS...`), and the
help texts name an argument as its usage line does (RUN). `style_every_command` gives every command
of an app this class before click's command tree is made, so a new command cannot miss it.
"""

from __future__ import annotations

import typer
from typer.core import TyperCommand


class StyledCommand(TyperCommand):
    """A Typer command whose arguments are named in capitals, in its usage line and its help."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        for param in self.params:
            if param.param_type_name == "argument":
                param.metavar = (param.metavar or param.name).upper()

    def collect_usage_pieces(self, ctx) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name == "argument":
                pieces.append(usage_name(param))
            else:
                pieces.extend(param.get_usage_pieces(ctx))
        return pieces


def usage_name(argument) -> str:
    """RUN, [RUN] when it may be left out, RUN... or [RUN]... when it may be repeated."""
    name = argument.metavar if argument.required else f"[{argument.metavar}]"
    return name + ("..." if argument.nargs != 1 else "")


def style_every_command(app: typer.Typer) -> None:
    """Make every command of `app` and of its sub-apps a StyledCommand (or a subclass of it)."""
    for info in app.registered_commands:
        if info.cls in (None, TyperCommand):  # None or Typer's own default: no class of its own
            info.cls = StyledCommand
        elif not issubclass(info.cls, StyledCommand):
            name = info.name or info.callback.__name__
            raise TypeError(
                f"command {name}: its class {info.cls.__name__} must derive from "
                "StyledCommand (cli/help_style.py)"
            )
    for group in app.registered_groups:
        style_every_command(group.typer_instance)
