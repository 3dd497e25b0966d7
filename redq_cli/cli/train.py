"""`redq train` and `redq resume`: options -> RunConfig -> a training session. No maths here.

The RunConfig options are generated from the field specs (cli/typer_parameters.py);
the options below are the session's own (where the run folder goes, output).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from redq_cli.algo.field_roles import resume_config
from redq_cli.api import train_config
from redq_cli.cli.app import EXIT_INTERRUPTED, app, click_exceptions, guard
from redq_cli.cli.options_file import dump_train_options, read_options
from redq_cli.cli.typer_parameters import (
    PanelledCommand,
    resume_parameters,
    train_parameters,
    with_options,
)
from redq_cli.errors import ConfigError
from redq_cli.runs.folders import check_run_target, require_run_dir
from redq_cli.runs.reading import read_run_config
from redq_cli.train.events import MultiEvents
from redq_cli.train.tracking import TensorBoardEvents, require_tensorboard
from redq_cli.train.wandb_tracking import check_wandb_names, tracked_before, tracking_listener

QUIET_HELP = "Print only the run folder and a final summary. [default: off]"
TRACK_HELP = (
    "Also log to Weights & Biases: TensorBoard's scalars, the config and the "
    "--video-every videos (needs the [track] extra; WANDB_MODE=offline logs offline). "
    "[default: off]"
)
RESUME_TRACK_HELP = (
    "Go on logging to the run's W&B run, or stop (--no-track); needs the [track] "
    "extra. [default: on for a run tracked before]"
)


def _load_config_file(
    ctx: typer.Context, param: typer.CallbackParam, value: Optional[Path]
) -> Optional[Path]:
    """--config (eager): the file's options become the command's defaults, so flags on the command
    line win."""
    if value is not None:
        try:
            options = read_options(value, ctx.command)
        except ConfigError as exc:
            raise click_exceptions.BadParameter(str(exc), ctx=ctx, param=param) from None
        ctx.default_map = {**(ctx.default_map or {}), **options}
    return value


def _tensorboard_listener():
    require_tensorboard()
    return TensorBoardEvents()


@app.command(cls=PanelledCommand)
@with_options(train_parameters())
def train(
    ctx: typer.Context,
    *,
    name: Optional[str] = typer.Option(
        None,
        "--name",
        rich_help_panel="Output",
        help="Run folder name. [default: <expid>-<Env>-s<seed>]",
    ),
    runs_dir: Path = typer.Option(
        Path("runs"),
        "--runs-dir",
        rich_help_panel="Output",
        help="Where run folders go. [default: runs]",
    ),
    quiet: bool = typer.Option(False, "--quiet", rich_help_panel="Output", help=QUIET_HELP),
    tensorboard: bool = typer.Option(
        False,
        "--tensorboard",
        rich_help_panel="Output",
        help="Also write TensorBoard scalars to <run>/tensorboard/ (needs the "
        "[tensorboard] extra). [default: off]",
    ),
    track: bool = typer.Option(False, "--track", rich_help_panel="Output", help=TRACK_HELP),
    wandb_project_name: Optional[str] = typer.Option(
        None,
        "--wandb-project-name",
        rich_help_panel="Output",
        help="W&B project of --track. [default: $WANDB_PROJECT, else redq-cli]",
    ),
    wandb_entity: Optional[str] = typer.Option(
        None,
        "--wandb-entity",
        rich_help_panel="Output",
        help="W&B team or user of --track. [default: $WANDB_ENTITY, else your W&B default]",
    ),
    config: Optional[Path] = typer.Option(
        None,
        "--config",
        is_eager=True,
        callback=_load_config_file,
        help="TOML file of train options under their long flag names "
        "(n-critics = 5); flags given on the command line win. [default: none]",
    ),
    print_config: bool = typer.Option(
        False,
        "--print-config",
        help="Print the resolved options as a TOML file for --config and exit "
        "without training. [default: off]",
    ),
    **settings: Any,
):
    """Train an agent; writes runs/<expid>-<Env>-s<seed>/."""

    def build():
        check_run_target(runs_dir, name)
        check_wandb_names(track, wandb_project_name, wandb_entity)
        # The API's path: options to a config, then the env built and stepped once (bad env kwargs
        # and action spaces fail here); the device, networks and buffer are built by start_run
        # before it creates the run folder.
        return train_config(**settings)

    cfg = guard(build)
    if print_config:
        typer.echo(dump_train_options(cfg, settings["env_kwargs"]), nl=False)
        raise typer.Exit(0)
    from redq_cli.train.session import (
        start_run,  # torch: only once the options are known to be good
    )

    board = guard(_tensorboard_listener) if tensorboard else None
    # Without wandb: one warning here, and the run trains untracked.
    tracking = tracking_listener(wandb_project_name, wandb_entity, quiet) if track else None
    listener = MultiEvents(board, tracking)
    result = guard(lambda: start_run(cfg, runs_dir, name, quiet=quiet, extra_events=listener))
    raise typer.Exit(EXIT_INTERRUPTED if result.interrupted else 0)


@app.command(cls=PanelledCommand)
@with_options(resume_parameters())
def resume(
    run: Path = typer.Argument(..., help="Run folder to continue in place."),
    *,
    quiet: bool = typer.Option(False, "--quiet", rich_help_panel="Output", help=QUIET_HELP),
    track: Optional[bool] = typer.Option(
        None, "--track/--no-track", rich_help_panel="Output", help=RESUME_TRACK_HELP
    ),
    **overrides: Any,
):
    """Continue a run from its latest checkpoint, in its own folder.

    It goes on exactly where the checkpoint left it."""
    guard(lambda: _check_resume(run, overrides))
    from redq_cli.train.session import (
        resume_run,  # torch: only once the options are known to be good
    )

    tracked = guard(lambda: track or (track is None and tracked_before(run)))
    tracking = tracking_listener(quiet=quiet) if tracked else None
    result = guard(lambda: resume_run(run, overrides, quiet=quiet, extra_events=tracking))
    raise typer.Exit(EXIT_INTERRUPTED if result.interrupted else 0)


def _check_resume(run: Path, overrides: dict[str, Any]) -> None:
    """The checks of resume's options that need no torch: the folder, its config.json, the
    overrides."""
    resume_config(read_run_config(require_run_dir(run)), overrides)
