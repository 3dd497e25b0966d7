"""`redq sweep`: its grid axes (made from the RunConfig field specs), its own options, and the `redq
train` options it passes through to every run. Planning and running live in sweep/. No maths
here."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from redq_cli.algo.options_to_config import parse_options
from redq_cli.cli.app import app, guard
from redq_cli.cli.flags import AXIS_FIELDS, AXIS_HINTS, SWEEP_OWN_FIELDS
from redq_cli.cli.options_file import read_options
from redq_cli.cli.typer_parameters import (
    PanelledCommand,
    axis_option_name,
    passthrough_names,
    sweep_axis_parameters,
    with_options,
)
from redq_cli.errors import ConfigError

# `redq train` options a sweep passes through to every run (grid axes and sweep options are not
# among them).
PASSTHROUGH = passthrough_names()
# The grid axes by RunConfig field name (each the sweep option axis_option_name(name)), and the
# `redq train` options that a --config file gives a sweep as the sweep's own option (grid axes
# become a one-value axis, a file's `seed` fixes --seeds); every other key passes through to each
# run.
FILE_KEYS_FOR_SWEEP = {
    **{name: axis_option_name(name) for name in AXIS_FIELDS},
    **{name: name for name in SWEEP_OWN_FIELDS},
    "tensorboard": "tensorboard",
}


@app.command(
    cls=PanelledCommand, context_settings={"allow_extra_args": True, "ignore_unknown_options": True}
)
@with_options(sweep_axis_parameters())
def sweep(
    ctx: typer.Context,
    preset: Optional[str] = typer.Argument(
        None,
        help=(
            "'table1': the report's Table 1 (5 configurations, 13 runs per env). Omit to sweep the "
            "grid of the options below, or a --plan file's runs. [default: none]"
        ),
    ),
    *,
    steps: Optional[int] = typer.Option(
        None,
        "--steps",
        help=(
            "Total steps of every run, replacing a plan's own budgets (a larger value extends a "
            "finished sweep). [default: a plan's budgets; else 200000 lunar, 500000 bipedal]"
        ),
    ),
    name: Optional[str] = typer.Option(
        None,
        "--name",
        help=(
            "Sweep folder name under --runs-dir. [default: <preset>-<envs>, a plan's name, or "
            "sweep-<algos>-<envs>-<hash of the grid>]"
        ),
    ),
    runs_dir: Path = typer.Option(
        Path("runs"),
        "--runs-dir",
        help="Where the sweep folder goes (with Ray: a path every node can reach). [default: runs]",
    ),
    backend: str = typer.Option(
        "local",
        "--backend",
        help=(
            "local (process pool on this machine) or ray (tasks on a Ray cluster). [default: local]"
        ),
    ),
    workers: int = typer.Option(
        0,
        "--workers",
        help=(
            "Local backend: runs at once (0: one per core, at most the number of runs). "
            "[default: 0]"
        ),
    ),
    threads: int = typer.Option(
        0,
        "--threads",
        help=(
            "torch threads per run (0: cores // workers locally, cpus-per-run with Ray). "
            "[default: 0]"
        ),
    ),
    address: Optional[str] = typer.Option(
        None,
        "--address",
        help=(
            "Ray cluster address host:port or auto. [default: Ray's lookup: RAY_ADDRESS, a local "
            "cluster, else a new local instance]"
        ),
    ),
    cpus_per_run: float = typer.Option(
        1.0, "--cpus-per-run", help="Ray: CPUs reserved per run (fractions allowed). [default: 1]"
    ),
    gpus_per_run: float = typer.Option(
        0.0,
        "--gpus-per-run",
        help="Ray: GPUs reserved per run (fractions allowed, e.g. 0.25). [default: 0]",
    ),
    tensorboard: bool = typer.Option(
        False, "--tensorboard", help="Each run also writes TensorBoard scalars. [default: off]"
    ),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help=(
            "Print the runs it would start, resume or skip, each with its expected hours here, and "
            "the totals (core-hours, wall-clock), and stop. [default: off]"
        ),
    ),
    estimate: bool = typer.Option(
        True,
        "--estimate/--no-estimate",
        help=(
            "With --dry-run: time each distinct configuration for a few seconds (cached in the "
            "sweep folder's rates.json with the CPU's name) to print the expected hours. "
            "[default: on]"
        ),
    ),
    plan: Optional[Path] = typer.Option(
        None,
        "--plan",
        help=(
            "A plan file: named parts, each configurations with their seeds and budgets, run into "
            "one sweep folder (TOML; docs/sweeps-and-plots.md#sweep-plans). [default: none]"
        ),
    ),
    part: Optional[str] = typer.Option(
        None,
        "--part",
        help=(
            "With --plan: run only this part (--dry-run lists each run's part). "
            "[default: every part]"
        ),
    ),
    config: Optional[Path] = typer.Option(
        None,
        "--config",
        help=(
            "TOML file of `redq train` options (as for `redq train --config`) fixed for every "
            "run; options on the command line win. [default: none]"
        ),
    ),
    **axes: Any,
):
    """Train a grid of configurations x seeds, a preset, or plan parts.

    The runs go into runs/<sweep>/; finished runs are skipped and unfinished ones resumed. Any other
    `redq train` option (e.g. --start-steps, --hidden, --eval-every) passes through to every run."""
    # The sweep machinery (grid, planning, backends, the live view; its import time:
    # docs/performance.md) loads when a sweep starts, not at every `redq` start; sweep_command is
    # looked up now because tests replace it.
    from redq_cli.sweep import command as sweep_command

    train_command = ctx.parent.command.get_command(ctx.parent, "train")
    options = dict(**axes, steps=steps, threads=threads, tensorboard=tensorboard)
    run_defaults: dict = {}
    if config is not None:
        options, run_defaults = guard(
            lambda: apply_config_file(ctx, config, train_command, options)
        )
    preset, overrides = guard(
        lambda: parse_passthrough(train_command, preset, ctx.args, run_defaults)
    )
    grid_axes = {
        field_name: options.pop(axis_option_name(field_name)) for field_name in AXIS_FIELDS
    }
    req = sweep_command.SweepRequest(
        preset=preset,
        axes=grid_axes,
        **options,
        name=name,
        runs_dir=runs_dir,
        backend=backend,
        workers=workers,
        address=address,
        cpus_per_run=cpus_per_run,
        gpus_per_run=gpus_per_run,
        dry_run=dry_run,
        plan=plan,
        part=part,
        estimate=estimate,
        overrides=overrides,
    )
    raise typer.Exit(guard(lambda: sweep_command.sweep_command(req)))


def apply_config_file(
    ctx, path, train_command, options: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A --config file's train options -> (the sweep's options, pass-through defaults for every
    run).

    `options` holds the sweep's own option values; a file value replaces one only where the command
    line did not give it, so flags on the command line win here as they do in `redq train --config`.
    """
    sweep_params = {param.name: param for param in ctx.command.params}
    options, run_defaults = dict(options), {}
    for name, value in read_options(path, train_command).items():
        if name not in FILE_KEYS_FOR_SWEEP:
            run_defaults[name] = value
            continue
        target = FILE_KEYS_FOR_SWEEP[name]
        source = ctx.get_parameter_source(target)
        if source is not None and source.name == "COMMANDLINE":
            continue
        if isinstance(value, list):  # a list in the file is a grid axis: 5,10
            value = ",".join(str(v) for v in value)
        try:
            options[target] = sweep_params[target].process_value(ctx, value)
        except Exception as exc:  # click's BadParameter for a value of the wrong type
            raise ConfigError(
                f"{path}: bad value {value!r} for {name.replace('_', '-')}: {exc}"
            ) from None
    return options, run_defaults


def parse_passthrough(
    train_command, preset: Optional[str], args: list[str], defaults: Optional[dict[str, Any]] = None
) -> tuple[Optional[str], dict]:
    """Split the sweep's extra arguments into the preset and `redq train` options for every run.

    Unknown options reach the sweep as plain tokens (the first one may even
    land in the preset argument), so all of them are parsed with train's own
    parser; the one positional it finds (train's ENV slot) is the preset.
    `defaults` (from a --config file) apply where the tokens do not give the option.
    """
    tokens = list(args)
    if preset is not None and preset.startswith("-"):
        tokens, preset = [preset, *tokens], None
    if not tokens and not defaults:
        return preset, {}
    try:
        ctx = train_command.make_context(
            "train", tokens, resilient_parsing=False, default_map=defaults
        )
    except Exception as exc:  # click usage errors: unknown option, bad value
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        raise ConfigError(f"sweep: {message}") from None
    given = {
        name: value
        for name, value in ctx.params.items()
        if (src := ctx.get_parameter_source(name)) is not None
        and src.name in ("COMMANDLINE", "DEFAULT_MAP")
    }
    positional = given.pop("env", None)
    if positional is not None:
        if preset is not None:
            raise ConfigError(
                f"sweep takes one preset, got {preset!r} and {positional!r} (envs go in --env)"
            )
        preset = positional
    refused = sorted(set(given) - set(PASSTHROUGH))
    if refused:
        flags = ", ".join(
            "--"
            + name.replace("_", "-")
            + (f" (use {AXIS_HINTS[name]})" if name in AXIS_HINTS else "")
            for name in refused
        )
        raise ConfigError(
            f"sweep: {flags} cannot pass through to the runs; see `redq sweep --help`"
        )
    return preset, parse_options(given)
