"""The Typer app of `redq`: the root options, the error guard every command runs its work in, and
`main(argv)`, the one exit path: 0 done, 2 bad usage or input, 1 failure at run time, 130
interrupted (docs/reliability.md). The command modules (cli/train.py, ...) register their commands
on `app`; cli/__init__.py imports them all.
"""

from __future__ import annotations

from typing import Callable, Optional, TypeVar

import typer

# typer vendors click from 0.26 (pyproject.toml pins that range): its exceptions are typer's own.
from typer._click import exceptions as click_exceptions

from redq_cli import __version__
from redq_cli.cli.help_style import style_every_command
from redq_cli.cli.output_encoding import make_output_safe
from redq_cli.errors import ConfigError, NotFinite, OutputWriteError, RunError, first_line
from redq_cli.number_limits import numbers_checked

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    help=(
        "Train, resume, evaluate and render REDQ / SAC / DroQ / CrossQ agents on Gymnasium Box2D"
        " tasks."
    ),
)

EXIT_USAGE, EXIT_FAILURE, EXIT_INTERRUPTED = 2, 1, 130
STATE = {"debug": False}
T = TypeVar("T")


def _print_version(value: bool) -> None:
    """--version: the installed package's version, read from its metadata (no torch import)."""
    if value:
        # costs import time (docs/performance.md): only --version reads it
        from importlib.metadata import PackageNotFoundError, version

        try:
            typer.echo(f"redq-cli {version('redq-cli')}")
        except PackageNotFoundError:
            typer.echo(f"redq-cli {__version__} (not installed)")
        raise typer.Exit(0)


@app.callback()
def _root(
    debug: bool = typer.Option(
        False, "--debug", help="Show tracebacks for run-time failures. [default: off]"
    ),
    version: bool = typer.Option(
        False,
        "--version",
        is_eager=True,
        callback=_print_version,
        help="Print the package version and exit. [default: off]",
    ),
):
    STATE["debug"] = debug


def guard(fn: Callable[[], T]) -> T:
    """Run fn; bad input -> one line + exit 2; run-time failure -> message + exit 1."""
    try:
        return fn()
    except (ConfigError, RunError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_USAGE)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    except typer.Exit:
        raise
    except (OutputWriteError, NotFinite) as exc:  # a run-time failure with its own readable message
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_FAILURE)
    except Exception as exc:  # noqa: BLE001 - the CLI's last line of defence
        if STATE["debug"]:
            raise
        typer.echo(
            f"error: {type(exc).__name__}: {first_line(exc)}"
            " (rerun with --debug for the traceback)",
            err=True,
        )
        raise typer.Exit(EXIT_FAILURE)


def build_command():
    """The click command tree, with typer's own default display turned off where the help already
    says it.

    Every command's usage line is in one style (cli/help_style.py)."""
    style_every_command(app)
    command = typer.main.get_command(app)

    def walk(cmd):
        for param in getattr(cmd, "params", []):
            if "[default:" in (getattr(param, "help", None) or ""):
                param.show_default = False
        if getattr(cmd, "callback", None) is not None:  # every number checked first
            flags = {p.name: max(p.opts, key=len) for p in getattr(cmd, "params", []) if p.opts}
            cmd.callback = numbers_checked(cmd.callback, flags)
        for sub in getattr(cmd, "commands", {}).values():
            walk(sub)

    walk(command)
    return command


def main(argv: Optional[list[str]] = None) -> int:
    """Console-script entry point: every way out of a command becomes its exit code and at most one
    line."""
    make_output_safe()  # an ASCII or other non-UTF terminal gets ASCII, never a UnicodeEncodeError
    try:
        rv = build_command()(args=argv, standalone_mode=False, prog_name="redq")
        return rv if isinstance(rv, int) else 0
    except click_exceptions.UsageError as exc:
        hint = f" (see `{exc.ctx.command_path} --help`)" if exc.ctx is not None else ""
        typer.echo(f"error: {exc.format_message()}{hint}", err=True)
        return EXIT_USAGE
    except typer.Exit as exc:
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("interrupted", err=True)
        return EXIT_INTERRUPTED
    except (ConfigError, RunError) as exc:  # raised outside a guard (an option callback)
        typer.echo(f"error: {exc}", err=True)
        return EXIT_USAGE
    except click_exceptions.ClickException as exc:
        typer.echo(f"error: {exc.format_message()}", err=True)
        return exc.exit_code
    except Exception as exc:  # noqa: BLE001 - nothing escapes as a traceback without --debug
        if STATE["debug"]:
            raise
        typer.echo(
            f"error: {type(exc).__name__}: {first_line(exc)}"
            " (rerun with --debug for the traceback)",
            err=True,
        )
        return EXIT_FAILURE
