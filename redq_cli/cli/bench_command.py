"""`redq bench`: the RunConfig options that shape the timed update (generated) and bench's own. No
maths here."""

from __future__ import annotations

from typing import Any

import typer

from redq_cli.cli.app import app, guard
from redq_cli.cli.typer_parameters import PanelledCommand, bench_parameters, with_options
from redq_cli.train.bench_options import BENCH_DEFAULTS, BenchOptions, bench_config


@app.command(cls=PanelledCommand)
@with_options(bench_parameters(**BENCH_DEFAULTS))
def bench(
    env: str = typer.Argument(
        "bipedal",
        help="Env alias or Gymnasium id (only its dimensions and steps matter). [default: bipedal]",
    ),
    *,
    steps: int = typer.Option(
        20,
        "--steps",
        rich_help_panel="Timing",
        help="Timed environment steps (each does G critic updates). [default: 20]",
    ),
    warmup: int = typer.Option(
        3,
        "--warmup",
        rich_help_panel="Timing",
        help="Untimed steps first (torch.compile happens here). [default: 3]",
    ),
    rss_1m: bool = typer.Option(
        True,
        "--rss-1m/--no-rss-1m",
        rich_help_panel="Timing",
        help="Also report the peak RSS of a 1M-transition buffer (child process, a few "
        "seconds). [default: on]",
    ),
    floor: bool = typer.Option(
        True,
        "--floor/--no-floor",
        rich_help_panel="Timing",
        help="Also time the step's matrix products on each path torch offers and "
        "report the step against that floor (CPU; a few seconds). [default: on]",
    ),
    json_out: bool = typer.Option(
        False, "--json", help="Print one JSON object on stdout. [default: off]"
    ),
    **settings: Any,
):
    """Time the training phase of one configuration.

    It times act, env step, G critic updates and the policy update on a pre-filled buffer."""
    opts = guard(
        lambda: BenchOptions(
            env=env, steps=steps, warmup=warmup, rss_1m=rss_1m, floor=floor, **settings
        )
    )
    guard(lambda: bench_config(opts))  # every error in the options, before torch is imported
    from redq_cli.train.bench import bench_command

    raise typer.Exit(guard(lambda: bench_command(opts, json_out)))
