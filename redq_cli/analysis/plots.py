"""Figure 3 (learning curves with a band across seeds), the same against training hours, Figure 4 (training hours).

The maths lives in small pure functions in curves.py (smoothing, the common
grid, the band, and the rule for averaging runs of unequal length); the
figures only draw what they return. The legend gives each configuration's
seed count, and a line turns dotted where only some of its seeds still have
data. The summary table printed after the figures is summary.py's.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Optional

import numpy as np

from redq_cli.algo.config import ConfigError
from redq_cli.returns import RETURN_WINDOW
from redq_cli.analysis.curves import Curve, aggregate, band_caption, band_of, extend_to_end, trailing_mean
from redq_cli.algo.envs import resolve_env, reward_threshold
from redq_cli.analysis.listing import RunRecord, Warn, load_runs, warn_stderr
from redq_cli.errors import RunError

# ---------------------------------------------------------------------------- runs -> series

def run_series(run: RunRecord, metric: str, x_axis: str, smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of one run: smoothed training return (or eval mean) against steps or training hours."""
    table = run.episodes if metric == "train" else run.evals
    column = "return" if metric == "train" else "mean_return"
    if not len(table.get("step", ())):
        return np.zeros(0), np.zeros(0)
    y = trailing_mean(table[column], smooth)
    x = table["step"] if x_axis == "steps" else table["time_s"] / 3600.0
    return extend_to_end(x, y, run_end(run, x_axis))


def curve_smoothing(metric: str, x_axis: str, smooth: Optional[int]) -> int:
    """Check --metric and --x; the trailing-mean window: `smooth`, by default 100 episodes (train) or 1 (eval)."""
    if metric not in ("train", "eval"):
        raise ConfigError(f"--metric must be train or eval, got {metric!r}")
    if x_axis not in ("steps", "time"):
        raise ConfigError(f"--x must be steps or time, got {x_axis!r}")
    if smooth is not None and smooth < 1:
        raise ConfigError(f"--smooth must be at least 1, got {smooth}")
    return smooth if smooth is not None else (RETURN_WINDOW if metric == "train" else 1)


def run_end(run: RunRecord, x_axis: str) -> Optional[float]:
    """How far the run got: its last step, or its training hours, as the status and the CSVs record them."""
    return float(run.step_done) if x_axis == "steps" else run.train_hours


def group_runs(runs: list[RunRecord]) -> dict[str, dict[str, list[RunRecord]]]:
    """env id -> experiment id -> runs (envs are never mixed in one panel)."""
    groups: dict[str, dict[str, list[RunRecord]]] = {}
    for run in runs:
        groups.setdefault(run.env_id, {}).setdefault(run.experiment_id, []).append(run)
    return {env: dict(sorted(cfgs.items(), key=_config_order)) for env, cfgs in sorted(groups.items())}


def _config_order(item: tuple[str, list[RunRecord]]):
    """Table 1 order: SAC before REDQ before DroQ, then alpha, N, G, M."""
    exp_id, runs = item
    c = runs[0].config
    alpha = c.get("alpha")
    return ({"sac": 0, "redq": 1, "droq": 2}.get(c.get("algo"), 3), float("inf") if alpha is None else alpha,
            c.get("n_critics") or 0, c.get("utd") or 0, c.get("m_subset") or 0, exp_id)


def sac_reference(configs: dict[str, list[RunRecord]], runs: list[RunRecord]) -> Optional[float]:
    """Hours of the SAC configuration a config is compared with: same alpha if present, else all SAC runs."""
    sac = [r for rs in configs.values() for r in rs if r.algo == "sac" and r.train_hours is not None]
    same_alpha = [r for r in sac if r.alpha == runs[0].alpha]
    chosen = same_alpha or sac
    return float(np.mean([r.train_hours for r in chosen])) if chosen else None


# ---------------------------------------------------------------------------- figures

FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}


def _save(fig, path: Path) -> None:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ConfigError(f"--out must end in .png, .svg or .pdf, got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{secrets.token_hex(4)}")
    try:
        fig.savefig(tmp, format=fmt, dpi=130, bbox_inches="tight")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _colors(groups) -> dict[str, tuple]:
    from matplotlib import colormaps

    ids = sorted({exp for configs in groups.values() for exp in configs})
    cmap = colormaps["tab10" if len(ids) <= 10 else "tab20"]
    return {exp: cmap(i % cmap.N) for i, exp in enumerate(ids)}


def plot_curves(groups, path: Path, metric: str, x_axis: str, smooth: int, band: str, points: int) -> dict:
    """Figure 3: one panel per env, one line per configuration, band across seeds. Returns the curves."""
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

    colors = _colors(groups)
    fig = Figure(figsize=(6.4 * len(groups), 4.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(groups), squeeze=False)[0])
    curves: dict[str, dict[str, Curve]] = {}
    seed_counts = []
    for ax, (env_id, configs) in zip(axes, groups.items()):
        for exp_id, runs in configs.items():
            series = [s for s in (run_series(r, metric, x_axis, smooth) for r in runs) if len(s[0])]
            if not series:
                continue
            curve = aggregate(series, points=points, band=band)
            curves.setdefault(env_id, {})[exp_id] = curve
            full = curve.count == len(series)
            partial = ~full & (curve.count > 0)
            joined = partial | np.r_[partial[1:], False] | np.r_[False, partial[:-1]]  # no gap at the seam
            ax.plot(curve.grid, np.where(full, curve.mean, np.nan), color=colors[exp_id], lw=1.6,
                    label=f"{exp_id} (n={len(series)})")
            if partial.any():
                ax.plot(curve.grid, np.where(joined, curve.mean, np.nan), color=colors[exp_id], lw=1.2, ls=":")
            seed_counts.append(len(series))
            if len(series) >= 2:  # one seed has no spread: draw nothing rather than a zero-width band
                ax.fill_between(curve.grid, curve.lo, curve.hi, color=colors[exp_id], alpha=0.2, lw=0)
        threshold = reward_threshold(env_id)
        if threshold is not None:
            ax.axhline(threshold, color="0.4", ls="--", lw=0.9, label=f"solved ({threshold:g})")
        ax.set_title(env_id)
        ax.set_xlabel("environment steps" if x_axis == "steps" else "training time (hours)")
        ax.set_ylabel("training episode return" if metric == "train" else "evaluation return (deterministic)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="best")
    what = (f"training return smoothed over the last {smooth} episodes" if metric == "train"
            else "mean evaluation return" + (f", smoothed over {smooth} evaluations" if smooth > 1 else ""))
    # Two short lines: one long line is clipped by a single-panel figure.
    fig.suptitle(f"{what[0].upper()}{what[1:]}\n{band_caption(band, seed_counts)}", fontsize="medium")
    _save(fig, path)
    return curves


def plot_hours(groups, path: Path, band: str) -> dict[str, dict[str, tuple[float, Optional[float]]]]:
    """Figure 4: training hours per configuration (mean over seeds, error bars), ratio to SAC on each bar."""
    from matplotlib.figure import Figure

    colors = _colors(groups)
    widest = max(len(c) for c in groups.values())
    fig = Figure(figsize=(max(5.0, 1.3 * widest) * len(groups), 4.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(groups), squeeze=False)[0])
    bars: dict[str, dict[str, tuple[float, Optional[float]]]] = {}
    seed_counts = []
    for ax, (env_id, configs) in zip(axes, groups.items()):
        names, means, errs, ratios = [], [], [], []
        for exp_id, runs in configs.items():
            hours = np.array([r.train_hours for r in runs if r.train_hours is not None])
            if not len(hours):
                continue
            mean = float(hours.mean())
            lo, hi = band_of(hours[:, None], band)
            ref = sac_reference(configs, runs)
            ratio = mean / ref if ref else None
            names.append(exp_id)
            means.append(mean)
            # One seed has no spread: no error bar (NaN draws none) rather than a cap at the mean.
            errs.append([mean - lo[0], hi[0] - mean] if len(hours) >= 2 else [np.nan, np.nan])
            ratios.append(ratio)
            seed_counts.append(len(hours))
            bars.setdefault(env_id, {})[exp_id] = (mean, ratio)
        pos = np.arange(len(names))
        ax.bar(pos, means, yerr=np.array(errs).T if errs else None, capsize=4,
               color=[colors[n] for n in names])
        for p, m, e, ratio in zip(pos, means, errs, ratios):
            label = hours_label(m) + (f"\n{ratio:.1f}× SAC" if ratio is not None else "")
            ax.text(p, m + np.nan_to_num(e[1]), label, ha="center", va="bottom", fontsize="small")
        ax.set_xticks(pos, names, rotation=25, ha="right", fontsize="small")
        ax.set_ylabel("training time (hours)")
        ax.set_title(env_id)
        ax.margins(y=0.2)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Training time per configuration\n{band_caption(band, seed_counts, 'error bars')}; "
                 "ratio to SAC with the same alpha", fontsize="medium")
    _save(fig, path)
    return bars


def hours_label(hours: float) -> str:
    """'3.42 h' for real runs, '4.5 min' for short ones (which would all read '0.00 h')."""
    return f"{hours:.2f} h" if hours >= 0.1 else f"{hours * 60:.1f} min"


# ---------------------------------------------------------------------------- the command

def default_outputs(paths: list[Path], out: Optional[Path]) -> tuple[Path, Path, Path]:
    """Figure 3, Figure 4 (<name>-time) and the return against training hours (<name>-hours)."""
    if out is None:
        first = Path(paths[0])
        base = first if first.is_dir() else Path(".")
        out = base / "curves.png"
    out = Path(out)
    return out, out.with_name(f"{out.stem}-time{out.suffix}"), out.with_name(f"{out.stem}-hours{out.suffix}")


def select_runs(runs: list[RunRecord], env: Optional[str], metric: str, warn: Warn) -> list[RunRecord]:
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
        raise RunError("nothing to plot: no run has " +
                       ("finished episodes" if metric == "train" else "evaluations (train with --eval-every > 0)"))
    return kept


def plot_command(paths: list[Path], out: Optional[Path], metric: str = "train", x_axis: str = "steps",
                 band: str = "ci", smooth: Optional[int] = None, markdown: bool = False,
                 env: Optional[str] = None, points: int = 200, warn: Warn = warn_stderr,
                 baseline: Optional[str] = None, thresholds: Optional[list[float]] = None,
                 json_out: bool = False) -> int:
    # a cycle: summary.py and summary_table.py import this module
    from redq_cli.analysis import summary, summary_table

    smooth = curve_smoothing(metric, x_axis, smooth)
    band_of(np.zeros((1, 1)), band)  # validates --band before any work
    if points < 2:
        raise ConfigError(f"--points must be at least 2, got {points}")
    if markdown and json_out:
        raise ConfigError("--markdown and --json each print the summary; pick one")
    summary.check_thresholds(thresholds)
    curves_path, hours_path, hours_curves_path = default_outputs(paths, out)
    if curves_path.suffix.lower() not in FORMATS:
        raise ConfigError(f"--out must end in .png, .svg or .pdf, got {curves_path.name!r}")
    runs = load_runs(paths, warn)
    if not runs:
        raise RunError(f"no run folders under {', '.join(map(str, paths))}")
    groups = group_runs(select_runs(runs, env, metric, warn))
    baseline = summary.resolve_baseline(groups, baseline)
    plot_curves(groups, curves_path, metric, x_axis, smooth, band, points)
    warn(f"wrote {curves_path}")
    figures = {"curves": str(curves_path)}
    if x_axis == "steps":  # the same curves against training hours, for the steps-or-hours trade-off
        plot_curves(groups, hours_curves_path, metric, "time", smooth, band, points)
        warn(f"wrote {hours_curves_path}")
        figures["curves_hours"] = str(hours_curves_path)
    plot_hours(group_runs(runs if not env else [r for r in runs if r.env_id in groups]), hours_path, band)
    warn(f"wrote {hours_path}")
    figures["train_hours"] = str(hours_path)
    output = "json" if json_out else "markdown" if markdown else "rich"
    summary_table.print_summary(groups, metric, smooth, band, baseline, thresholds, output, figures, warn)
    return 0
