"""The commands that read run folders into tables and figures: `redq ls` and `redq plot`."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from redq_cli.analysis.listing import ls_command as list_runs
from redq_cli.analysis.plot_command import plot_command
from redq_cli.cli.app import app, guard


@app.command()
def plot(
    runs: List[Path] = typer.Argument(
        ..., help="Run folders and/or sweep folders (searched recursively)."
    ),
    out: Optional[Path] = typer.Option(
        None,
        "--out",
        help="Learning-curve figure (.png, .svg or .pdf); beside it go "
        "<name>-hours<ext> (the curves against training hours, with --x steps) and "
        "<name>-time<ext> (training time per configuration). [default: <first folder>/curves.png; "
        "redq-output/<its name>/curves.png when it is or holds a published record, or is not "
        "writable]",
    ),
    metric: str = typer.Option(
        "train",
        "--metric",
        help="train (episodes.csv, smoothed) or eval (evals.csv). [default: train]",
    ),
    x: str = typer.Option(
        "steps", "--x", help="steps (environment steps) or time (training hours). [default: steps]"
    ),
    band: str = typer.Option(
        "ci",
        "--band",
        help="ci (95% bootstrap CI of the mean over seeds) or std (±1 std). [default: ci]",
    ),
    smooth: Optional[int] = typer.Option(
        None, "--smooth", help="Episodes in the trailing mean. [default: 100 for train, 1 for eval]"
    ),
    env: Optional[str] = typer.Option(
        None, "--env", help="Only runs of this env (alias or id). [default: all, one panel per env]"
    ),
    points: int = typer.Option(
        200, "--points", help="Points of the common step grid. [default: 200]"
    ),
    markdown: bool = typer.Option(
        False, "--markdown", help="Print the summary table as Markdown. [default: rich table]"
    ),
    baseline: Optional[str] = typer.Option(
        None,
        "--baseline",
        help=(
            "Configuration (experiment id) the probability of improvement compares with. [default: "
            "SAC_alpha0.2 when plotted, else none]"
        ),
    ),
    threshold: List[float] = typer.Option(
        [],
        "--threshold",
        help=(
            "Return whose first crossing (steps and hours) the table shows; repeatable. [default: "
            "the env's solve threshold, 200 lunar, 300 bipedal]"
        ),
    ),
    json_out: bool = typer.Option(
        False,
        "--json",
        help="Print the summary's numbers as one JSON document on stdout. [default: off]",
    ),
    rates: Optional[Path] = typer.Option(
        None,
        "--rates",
        help=(
            "A rate file (as study/rates.py writes it): every wall-clock figure and the hours to a "
            "threshold use its seconds per step, measured side by side on one machine, instead of "
            "the hours each run measured (which the table keeps beside them). [default: the "
            "measured hours]"
        ),
    ),
):
    """Plot learning curves and training hours; print a summary table.

    Figure 3 (learning curves, band across seeds), the same against training hours, Figure 4
    (training hours, ratio to SAC) and a summary table (IQM, probability of improvement, steps and
    hours to a threshold)."""
    raise typer.Exit(
        guard(
            lambda: plot_command(
                runs,
                out,
                metric=metric,
                x_axis=x,
                band=band,
                smooth=smooth,
                markdown=markdown,
                env=env,
                points=points,
                baseline=baseline,
                thresholds=list(threshold),
                json_out=json_out,
                rates=rates,
            )
        )
    )


@app.command("ls")
def ls_command(
    runs_dir: Path = typer.Argument(
        Path("runs"), help="Folder of runs (sweeps included) or one run folder. [default: runs]"
    ),
    json_out: bool = typer.Option(
        False, "--json", help="Print one JSON list of runs on stdout. [default: off]"
    ),
):
    """List runs and how far each has got.

    One row per run: env, experiment id, seed, steps, last-100 return, best eval, status and wall
    time."""
    raise typer.Exit(guard(lambda: list_runs(runs_dir, json_out)))
