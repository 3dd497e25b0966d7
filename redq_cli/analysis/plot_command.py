"""`redq plot`: the figures of plots.py, then the summary table of summary.py and summary_table.py.

The command sits above the modules it uses, so none of them imports another one back.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from redq_cli.algo.config import ConfigError
from redq_cli.algo.envs import resolve_env
from redq_cli.analysis import summary, summary_table
from redq_cli.analysis.curves import band_of, curve_smoothing
from redq_cli.analysis.listing import RunRecord, load_runs, without_damaged
from redq_cli.analysis.plots import FORMATS, group_runs, plot_curves, plot_hours
from redq_cli.analysis.rate_clock import RateClock
from redq_cli.errors import RunError, Warn, bad_runs_exit, warn_stderr
from redq_cli.runs.read_only import outputs_home


def default_outputs(
    paths: list[Path], out: Optional[Path], note: Warn = warn_stderr
) -> tuple[Path, Path, Path]:
    """Figure 3, Figure 4 (<name>-time) and the return against training hours (<name>-hours).

    By default into the first folder, unless it is (or holds) a published record or is not writable:
    then into redq-output/<its name>/ (runs/read_only.py), and `note` says so."""
    if out is None:
        first = Path(paths[0])
        base = outputs_home(first, note) if first.is_dir() else Path(".")
        out = base / "curves.png"
    out = Path(out)
    return (
        out,
        out.with_name(f"{out.stem}-time{out.suffix}"),
        out.with_name(f"{out.stem}-hours{out.suffix}"),
    )


def select_runs(
    runs: list[RunRecord], env: Optional[str], metric: str, warn: Warn
) -> list[RunRecord]:
    if env:
        env_id = resolve_env(env).env_id
        found = sorted({r.env_id for r in runs})
        runs = [r for r in runs if r.env_id == env_id]
        if not runs:
            raise ConfigError(f"no runs of {env_id} (found: {', '.join(found)})")
    kept = []
    for run in runs:
        table = run.episodes if metric == "train" else run.evals
        if not len(table.get("step", ())):
            file = "episodes.csv" if metric == "train" else "evals.csv"
            warn(f"warning: skipping {run.path}: no rows in {file} yet")
            continue
        kept.append(run)
    if not kept:
        raise RunError(
            "nothing to plot: no run has "
            + (
                "finished episodes"
                if metric == "train"
                else "evaluations (train with --eval-every > 0)"
            )
        )
    return kept


def plot_command(
    paths: list[Path],
    out: Optional[Path],
    metric: str = "train",
    x_axis: str = "steps",
    band: str = "ci",
    smooth: Optional[int] = None,
    markdown: bool = False,
    env: Optional[str] = None,
    points: int = 200,
    warn: Warn = warn_stderr,
    baseline: Optional[str] = None,
    thresholds: Optional[list[float]] = None,
    json_out: bool = False,
    rates: Optional[Path] = None,
) -> int:
    smooth = curve_smoothing(metric, x_axis, smooth)
    band_of(np.zeros((1, 1)), band)  # validates --band before any work
    if points < 2:
        raise ConfigError(f"--points must be at least 2, got {points}")
    if markdown and json_out:
        raise ConfigError("--markdown and --json each print the summary; pick one")
    summary.check_thresholds(thresholds)
    curves_path, hours_path, hours_curves_path = default_outputs(paths, out, warn)
    if curves_path.suffix.lower() not in FORMATS:
        raise ConfigError(f"--out must end in .png, .svg or .pdf, got {curves_path.name!r}")
    clock = RateClock.load(rates) if rates is not None else None
    found = load_runs(paths, warn, keep_damaged=True)
    runs, damaged = without_damaged(found, warn)  # plotted without them, named, exit 1 at the end
    if not runs:
        raise RunError(
            f"no run folders under {', '.join(map(str, paths))}"
            if not found
            else f"nothing to plot under {', '.join(map(str, paths))}: every run found is "
            "damaged (named above)"
        )
    if clock:
        runs = [clock.retime(r) for r in runs]
    label = clock.label if clock else ""
    groups = group_runs(select_runs(runs, env, metric, warn))
    baseline = summary.resolve_baseline(groups, baseline)
    plot_curves(groups, curves_path, metric, x_axis, smooth, band, points, label)
    warn(f"wrote {curves_path}")
    figures = {"curves": str(curves_path)}
    if (
        x_axis == "steps"
    ):  # the same curves against training hours, for the steps-or-hours trade-off
        plot_curves(groups, hours_curves_path, metric, "time", smooth, band, points, label)
        warn(f"wrote {hours_curves_path}")
        figures["curves_hours"] = str(hours_curves_path)
    plot_hours(
        group_runs(runs if not env else [r for r in runs if r.env_id in groups]),
        hours_path,
        band,
        label,
    )
    warn(f"wrote {hours_path}")
    figures["train_hours"] = str(hours_path)
    output = "json" if json_out else "markdown" if markdown else "rich"
    summary_table.print_summary(
        groups, metric, smooth, band, baseline, thresholds, output, figures, warn, clock
    )
    return bad_runs_exit(damaged, len(found), "damaged, not plotted", warn)
