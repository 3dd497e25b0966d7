"""The maths behind `redq plot`: smoothing, the common grid, the band across seeds (pure functions).

Aggregation rule for runs of unequal length: each run is sampled on a common
grid (from the earliest first point to the latest last point of the
configuration's runs) by holding its most recent value (the smoothed return as
known after the latest finished episode). A run contributes to a grid point
only between its own first and last point, so the mean and band at a point
use exactly the seeds that have data there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from redq_cli.algo.config import ConfigError
from redq_cli.analysis.listing import RunRecord
from redq_cli.analysis.stats import LEVEL, percentile_bootstrap
from redq_cli.returns import RETURN_WINDOW


def trailing_mean(values: np.ndarray, window: int) -> np.ndarray:
    """out[i] = mean(values[max(0, i-window+1) : i+1]): the mean of the last `window` episodes so
    far."""
    values = np.asarray(values, dtype=np.float64)
    if window < 1:
        raise ConfigError(f"--smooth must be at least 1, got {window}")
    csum = np.concatenate([[0.0], np.cumsum(values)])
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def common_grid(xs: list[np.ndarray], points: int) -> np.ndarray:
    """`points` evenly spaced positions from the earliest first x to the latest last x."""
    xs = [np.asarray(x) for x in xs if len(x)]
    if not xs:
        return np.zeros(0)
    lo, hi = min(float(x[0]) for x in xs), max(float(x[-1]) for x in xs)
    return np.array([lo]) if hi <= lo else np.linspace(lo, hi, points)


def hold_on_grid(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The last y at or before each grid point; NaN before the first and after the last x."""
    x, y, grid = np.asarray(x, float), np.asarray(y, float), np.asarray(grid, float)
    out = np.full(grid.shape, np.nan)
    if len(x) == 0:
        return out
    idx = np.searchsorted(x, grid, side="right") - 1
    inside = (idx >= 0) & (grid <= x[-1])
    out[inside] = y[idx[inside]]
    return out


def bootstrap_mean_ci(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap interval of the mean over rows, per column, ignoring NaNs (stats.py's
    bootstrap).

    samples: [runs, points]. The columns with the same runs present (a run has data from its first
    to its last point) are bootstrapped together, one batch each; one valid value gives a zero-width
    band.
    """
    samples = np.atleast_2d(np.asarray(samples, dtype=np.float64))
    lo = np.full(samples.shape[1], np.nan)
    hi = np.full(samples.shape[1], np.nan)
    present = ~np.isnan(samples)
    by_runs: dict[bytes, list[int]] = {}
    for column in range(samples.shape[1]):
        by_runs.setdefault(present[:, column].tobytes(), []).append(column)
    for columns in by_runs.values():
        rows = present[:, columns[0]]
        values = samples[np.ix_(rows, columns)].T  # [columns, runs]
        if values.shape[1] == 1:
            lo[columns] = hi[columns] = values[:, 0]
        elif values.shape[1] > 1:
            lo[columns], hi[columns] = percentile_bootstrap([values], np.mean)
    return lo, hi


def std_band(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """mean ± the sample standard deviation across rows (ddof=1; zero width for one run)."""
    samples = np.atleast_2d(np.asarray(samples, dtype=np.float64))
    count = np.sum(~np.isnan(samples), axis=0)
    mean = _nanmean(samples)
    sq = np.nansum((samples - mean) ** 2, axis=0)
    std = np.where(count > 1, np.sqrt(sq / np.maximum(count - 1, 1)), 0.0)
    std = np.where(count > 0, std, np.nan)
    return mean - std, mean + std


def _nanmean(samples: np.ndarray) -> np.ndarray:
    count = np.sum(~np.isnan(samples), axis=0)
    total = np.nansum(samples, axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


@dataclass
class Curve:
    grid: np.ndarray
    mean: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    count: np.ndarray  # runs with data at each grid point


def aggregate(
    series: list[tuple[np.ndarray, np.ndarray]],
    points: int = 200,
    band: str = "ci",
    grid: Optional[np.ndarray] = None,
) -> Curve:
    """Mean over runs of (x, y) series on a common grid, with a bootstrap-CI or ±std band."""
    if grid is None:
        grid = common_grid([x for x, _ in series], points)
    matrix = (
        np.vstack([hold_on_grid(x, y, grid) for x, y in series])
        if series
        else np.zeros((0, len(grid)))
    )
    lo, hi = band_of(matrix, band)
    return Curve(grid, _nanmean(matrix), lo, hi, np.sum(~np.isnan(matrix), axis=0))


def band_of(matrix: np.ndarray, band: str) -> tuple[np.ndarray, np.ndarray]:
    if band == "ci":
        return bootstrap_mean_ci(matrix)
    if band == "std":
        return std_band(matrix)
    raise ConfigError(f"--band must be ci or std, got {band!r}")


def first_crossing(x: np.ndarray, y: np.ndarray, threshold: float) -> Optional[float]:
    """The first x where y reaches the threshold (None if never)."""
    hits = np.nonzero(np.asarray(y) >= threshold)[0]
    return None if len(hits) == 0 else float(np.asarray(x)[hits[0]])


def extend_to_end(
    x: np.ndarray, y: np.ndarray, end: Optional[float]
) -> tuple[np.ndarray, np.ndarray]:
    """Hold the last value from the last point out to `end` (the step, or hour, the run reached).

    A run's CSV ends at its last finished episode (or evaluation), but training went on to the step
    its status or last checkpoint records; without this its curve would stop short of where the run
    got and, on the common grid, drop out of the mean early. The held value is the one the grid
    holds between points anyway: the latest known.
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if end is None or not len(x) or end <= x[-1]:
        return x, y
    return np.append(x, float(end)), np.append(y, y[-1])


BAND_WORDS = {
    ("ci", "shaded"): f"{LEVEL:.0%} bootstrap CI of the mean",
    ("std", "shaded"): "±1 std",
    ("ci", "error bars"): f"{LEVEL:.0%} bootstrap CI",
    ("std", "error bars"): "±1 std",
}


def band_caption(band: str, seed_counts: Sequence[int], kind: str = "shaded") -> str:
    """The subtitle line for the band actually drawn: one is drawn only for configurations with >= 2
    seeds.

    seed_counts: the number of runs of each configuration in the figure; kind: "shaded" or "error
    bars".
    """
    counts = [int(n) for n in seed_counts if n > 0]
    banded = sorted(n for n in counts if n >= 2)
    if not counts:
        return ""
    if not banded:
        return "one run per configuration, no band" if len(counts) > 1 else "one run, no band"
    seeds = f"{banded[0]} seeds" if banded[0] == banded[-1] else f"{banded[0]}-{banded[-1]} seeds"
    line = f"mean over seeds; {kind}: {BAND_WORDS[band, kind]} over {seeds}"
    if (
        band == "ci" and banded[0] == 2
    ):  # a percentile bootstrap of two values spans exactly the two
        line += " (for 2 seeds: their range)"
    return line + ("; none for one-seed configurations" if len(banded) < len(counts) else "")


# ---------------------------------------------------------------------------- a run -> its curve


def run_series(
    run: RunRecord, metric: str, x_axis: str, smooth: int
) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of one run: smoothed training return (or eval mean) against steps or training
    hours."""
    table = run.episodes if metric == "train" else run.evals
    column = "return" if metric == "train" else "mean_return"
    if not len(table.get("step", ())):
        return np.zeros(0), np.zeros(0)
    y = trailing_mean(table[column], smooth)
    x = table["step"] if x_axis == "steps" else table["time_s"] / 3600.0
    return extend_to_end(x, y, run_end(run, x_axis))


def curve_smoothing(metric: str, x_axis: str, smooth: Optional[int]) -> int:
    """Check --metric and --x; the trailing-mean window: `smooth`, by default 100 episodes (train)
    or 1 (eval)."""
    if metric not in ("train", "eval"):
        raise ConfigError(f"--metric must be train or eval, got {metric!r}")
    if x_axis not in ("steps", "time"):
        raise ConfigError(f"--x must be steps or time, got {x_axis!r}")
    if smooth is not None and smooth < 1:
        raise ConfigError(f"--smooth must be at least 1, got {smooth}")
    return smooth if smooth is not None else (RETURN_WINDOW if metric == "train" else 1)


def run_end(run: RunRecord, x_axis: str) -> Optional[float]:
    """How far the run got: its last step, or its training hours (on the rate clock with
    `plot --rates`)."""
    return float(run.step_done) if x_axis == "steps" else run.figure_hours
