"""Figure 3 (learning curves with a band across seeds), the same against training hours, Figure 4
(training hours).

The maths lives in small pure functions in curves.py (smoothing, the common
grid, the band, and the rule for averaging runs of unequal length); the
figures only draw what they return. The legend gives each configuration's
seed count, and a line turns dotted where only some of its seeds still have
data. `redq plot` itself (the figures, then summary.py's table) is
plot_command.py, above this module and the summary's.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Optional

import numpy as np

from redq_cli.algo.config import ConfigError
from redq_cli.algo.envs import reward_threshold
from redq_cli.analysis.curves import Curve, aggregate, band_caption, band_of, run_series
from redq_cli.analysis.listing import RunRecord
from redq_cli.formatting import hours_label


def group_runs(runs: list[RunRecord]) -> dict[str, dict[str, list[RunRecord]]]:
    """env id -> experiment id -> runs (envs are never mixed in one panel)."""
    groups: dict[str, dict[str, list[RunRecord]]] = {}
    for run in runs:
        groups.setdefault(run.env_id, {}).setdefault(run.experiment_id, []).append(run)
    return {
        env: dict(sorted(cfgs.items(), key=_config_order)) for env, cfgs in sorted(groups.items())
    }


def _config_order(item: tuple[str, list[RunRecord]]):
    """Table 1 order: SAC before REDQ before DroQ, then alpha, N, G, M."""
    exp_id, runs = item
    c = runs[0].config
    alpha = c.get("alpha")
    return (
        {"sac": 0, "redq": 1, "droq": 2}.get(c.get("algo"), 3),
        float("inf") if alpha is None else alpha,
        c.get("n_critics") or 0,
        c.get("utd") or 0,
        c.get("m_subset") or 0,
        exp_id,
    )


def sac_reference(configs: dict[str, list[RunRecord]], runs: list[RunRecord]) -> Optional[float]:
    """Hours of the SAC configuration a config is compared with: same alpha if present, else all SAC
    runs."""
    sac = [
        r for rs in configs.values() for r in rs if r.algo == "sac" and r.figure_hours is not None
    ]
    same_alpha = [r for r in sac if r.alpha == runs[0].alpha]
    chosen = same_alpha or sac
    return float(np.mean([r.figure_hours for r in chosen])) if chosen else None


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


def plot_curves(
    groups,
    path: Path,
    metric: str,
    x_axis: str,
    smooth: int,
    band: str,
    points: int,
    clock: str = "",
) -> dict:
    """Figure 3: one panel per env, one line per configuration, band across seeds. Returns the
    curves.

    clock: how the hours were found, for the time axis' label ("" for the hours the runs measured).
    """
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state
    from matplotlib.ticker import FuncFormatter

    colors = _colors(groups)
    fig = Figure(
        figsize=(8.4 * len(groups), 4.6), layout="constrained"
    )  # room for the legend beside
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
            joined = (
                partial | np.r_[partial[1:], False] | np.r_[False, partial[:-1]]
            )  # no gap at the seam
            ax.plot(
                curve.grid,
                np.where(full, curve.mean, np.nan),
                color=colors[exp_id],
                lw=1.6,
                label=f"{exp_id} (n={len(series)})",
            )
            if partial.any():
                ax.plot(
                    curve.grid,
                    np.where(joined, curve.mean, np.nan),
                    color=colors[exp_id],
                    lw=1.2,
                    ls=":",
                )
            seed_counts.append(len(series))
            if (
                len(series) >= 2
            ):  # one seed has no spread: draw nothing rather than a zero-width band
                ax.fill_between(
                    curve.grid, curve.lo, curve.hi, color=colors[exp_id], alpha=0.2, lw=0
                )
        threshold = reward_threshold(env_id)
        title = env_id
        if threshold is not None and threshold_fits(ax, threshold):
            ax.axhline(threshold, color="0.4", ls="--", lw=0.9, label=f"solved ({threshold:g})")
        elif threshold is not None:  # a line far above the data would crush the curves into a strip
            title += f" (solved at {threshold:g}, above every curve)"
        ax.set_title(title)
        ax.set_xlabel("environment steps" if x_axis == "steps" else hours_axis(clock))
        if x_axis == "steps":  # 50k, not 50000: six-digit ticks run into each other
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if v else "0"))
        ax.set_ylabel(
            "training episode return" if metric == "train" else "evaluation return (deterministic)"
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the data
    what = (
        f"training return smoothed over the last {smooth} episodes"
        if metric == "train"
        else "mean evaluation return"
        + (f", smoothed over {smooth} evaluations" if smooth > 1 else "")
    )
    # Two short lines: one long line is clipped by a single-panel figure.
    fig.suptitle(
        f"{what[0].upper()}{what[1:]}\n{band_caption(band, seed_counts)}", fontsize="medium"
    )
    _save(fig, path)
    return curves


def threshold_fits(ax, threshold: float) -> bool:
    """Whether the solved line lies within a quarter of the data's span above (or inside) it."""
    low, high = ax.dataLim.y0, ax.dataLim.y1
    if not (np.isfinite(low) and np.isfinite(high)) or high <= low:
        return True
    return threshold <= high + 0.25 * (high - low)


def hours_axis(clock: str) -> str:
    return (
        "training time (hours)" if not clock else f"training hours {clock}".replace(" (", "\n(", 1)
    )


def plot_hours(
    groups, path: Path, band: str, clock: str = ""
) -> dict[str, dict[str, tuple[float, Optional[float]]]]:
    """Figure 4: training hours per configuration (mean over seeds, error bars), ratio to SAC on
    each bar."""
    from matplotlib.figure import Figure

    colors = _colors(groups)
    widest = max(len(c) for c in groups.values())
    fig = Figure(figsize=(max(5.0, 1.3 * widest) * len(groups), 4.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(groups), squeeze=False)[0])
    bars: dict[str, dict[str, tuple[float, Optional[float]]]] = {}
    seed_counts, same_hours = [], 0
    for ax, (env_id, configs) in zip(axes, groups.items()):
        names, means, errs, ratios = [], [], [], []
        for exp_id, runs in configs.items():
            hours = np.array([r.figure_hours for r in runs if r.figure_hours is not None])
            if not len(hours):
                continue
            mean = float(hours.mean())
            lo, hi = band_of(hours[:, None], band)
            ref = sac_reference(configs, runs)
            ratio = mean / ref if ref else None
            names.append(exp_id)
            means.append(mean)
            # No spread (one seed, or every run of one budget on the rate clock): no error bar (NaN
            # draws none) rather than a zero-width cap at the mean.
            spread = len(hours) >= 2 and float(hours.max() - hours.min()) > 0
            errs.append([mean - lo[0], hi[0] - mean] if spread else [np.nan, np.nan])
            ratios.append(ratio)
            seed_counts.append(len(hours) if spread else 1)  # the caption counts bars drawn
            same_hours += len(hours) >= 2 and not spread
            bars.setdefault(env_id, {})[exp_id] = (mean, ratio)
        pos = np.arange(len(names))
        ax.bar(
            pos,
            means,
            yerr=np.array(errs).T if errs else None,
            capsize=4,
            color=[colors[n] for n in names],
        )
        for p, m, e, ratio in zip(pos, means, errs, ratios):
            label = hours_label(m) + (f"\n{ratio:.1f}× SAC" if ratio is not None else "")
            ax.text(p, m + np.nan_to_num(e[1]), label, ha="center", va="bottom", fontsize="small")
        ax.set_xticks(pos, names, rotation=25, ha="right", fontsize="small")
        ax.set_ylabel(hours_axis(clock))
        ax.set_title(env_id)
        ax.margins(y=0.2)
        ax.grid(axis="y", alpha=0.3)
    bars_drawn = band_caption(band, seed_counts, "error bars")
    if same_hours and not any(
        n >= 2 for n in seed_counts
    ):  # the rate clock: one budget, one number
        bars_drawn = "no error bars: the runs of each configuration have the same hours"
    fig.suptitle(
        f"Training time per configuration\n{bars_drawn}; ratio to SAC with the same alpha",
        fontsize="medium",
    )
    _save(fig, path)
    return bars
