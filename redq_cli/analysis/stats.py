"""Statistics for few seeds (Agarwal et al. 2021), as pure functions on arrays of per-run numbers.

- interquartile mean (IQM): the mean of the middle 50% of runs
  (`scipy.stats.trim_mean` cutting 25% at each end), robust to one outlying
  seed yet less noisy than the median;
- percentile bootstrap intervals (`scipy.stats.bootstrap`) that are
  stratified: when several environments are pooled each one's runs are
  resampled on their own, so every resample keeps each env's run count;
- probability of improvement P(X > Y) + 0.5 P(X = Y) over all run pairs of
  two configurations (averaged over envs when pooled);
- when the runs of one configuration first reach a threshold (median over
  runs, counting runs that never did as beyond their budget).

A sample of one run is held fixed in the bootstrap (resampling one value
gives itself, and scipy needs two); with no sample of two or more there is
no interval. The bootstrap seed is fixed, so the same runs always give the
same interval.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np
from scipy import stats as scipy_stats

LEVEL = 0.95  # of every interval: the summary's and the plots' bands
BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0  # fixed: the same runs always give the same interval
IQM_CUT = 0.25  # cut at each end: the interquartile mean


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its 95% interval (None when no sample has two runs) and the runs behind
    it."""

    value: float
    lo: Optional[float]
    hi: Optional[float]
    n: int


# ---------------------------------------------------------------------------- statistics of arrays


def iqm(values, axis: int = -1):
    """Interquartile mean: trim_mean cutting 25% at each end (floor(n/4) runs each side)."""
    return scipy_stats.trim_mean(np.asarray(values, dtype=np.float64), IQM_CUT, axis=axis)


def probability_of_improvement(x, y):
    """P(X > Y) + 0.5 P(X = Y) over all pairs of x's and y's last axes (leading axes are
    batches)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    greater = x[..., :, None] > y[..., None, :]
    equal = x[..., :, None] == y[..., None, :]
    return np.mean(greater + 0.5 * equal, axis=(-2, -1))


def normalise(values, random_return: float, threshold: float) -> np.ndarray:
    """0 at a uniform random policy's mean return, 1 at the env's solve threshold."""
    return (np.asarray(values, dtype=np.float64) - random_return) / (threshold - random_return)


def percentile_bootstrap(
    samples: Sequence[np.ndarray], statistic: Callable[..., np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """The LEVEL percentile-bootstrap interval (low, high) of statistic(*samples): the one bootstrap
    here.

    Each sample's last axis holds the runs and is resampled on its own; leading axes are batches
    (each gets its interval). `statistic` is vectorized (takes `axis=-1`). BOOTSTRAP_SAMPLES
    resamples from BOOTSTRAP_SEED.
    """
    result = scipy_stats.bootstrap(
        tuple(samples),
        statistic,
        n_resamples=BOOTSTRAP_SAMPLES,
        vectorized=True,
        axis=-1,
        method="percentile",
        confidence_level=LEVEL,
        rng=np.random.default_rng(BOOTSTRAP_SEED),
    )
    return result.confidence_interval.low, result.confidence_interval.high


def stratified_interval(
    samples: Sequence[np.ndarray], statistic: Callable[..., np.ndarray]
) -> Optional[tuple[float, float]]:
    """95% percentile-bootstrap interval of statistic(*samples), each sample resampled on its own.

    `statistic` takes the samples as arrays whose last axis holds the runs
    (leading axes: resamples). Samples of one value stay fixed; None when
    every sample has one value (nothing to resample).
    """
    samples = [np.asarray(s, dtype=np.float64) for s in samples]
    varying = [i for i, s in enumerate(samples) if len(s) >= 2]
    if not varying:
        return None

    def with_fixed(*draws, axis=-1):
        batch = draws[0].shape[:-1]
        full, k = [], 0
        for i, s in enumerate(samples):
            if i in varying:
                full.append(draws[k])
                k += 1
            else:
                full.append(np.broadcast_to(s, (*batch, len(s))))
        return statistic(*full)

    low, high = percentile_bootstrap([samples[i] for i in varying], with_fixed)
    return float(low), float(high)


def _pooled_iqm(*strata):
    return iqm(np.concatenate(strata, axis=-1))


def iqm_estimate(strata: Sequence[np.ndarray]) -> Estimate:
    """IQM of all runs pooled over the strata (envs), with a stratified bootstrap interval."""
    strata = [np.asarray(s, dtype=np.float64) for s in strata if len(s)]
    n = sum(len(s) for s in strata)
    if n == 0:
        raise ValueError("no runs to estimate from")
    interval = stratified_interval(strata, _pooled_iqm)
    return Estimate(float(_pooled_iqm(*strata)), *(interval or (None, None)), n)


def _mean_improvement(*pairs):
    xs, ys = pairs[0::2], pairs[1::2]
    return np.mean([probability_of_improvement(x, y) for x, y in zip(xs, ys)], axis=0)


def improvement_estimate(strata: Sequence[tuple[np.ndarray, np.ndarray]]) -> Estimate:
    """Probability that a run of X beats a run of Y, averaged over strata (envs), with its interval.

    strata: (x runs, y runs) per env that both configurations ran. n is the
    number of X runs.
    """
    pairs = [(np.asarray(x, float), np.asarray(y, float)) for x, y in strata if len(x) and len(y)]
    if not pairs:
        raise ValueError("no env with runs of both configurations")
    flat = [a for pair in pairs for a in pair]
    interval = stratified_interval(flat, _mean_improvement)
    return Estimate(
        float(_mean_improvement(*flat)), *(interval or (None, None)), sum(len(x) for x, _ in pairs)
    )


# ---------------------------------------------------------------------------- reaching a threshold


@dataclass(frozen=True)
class Reach:
    """When the runs of one configuration first reached a threshold (steps or hours)."""

    runs: int
    reached: int
    median: Optional[float]  # None when the median run did not reach it
    first: Optional[float]  # earliest among the runs that reached it
    last: Optional[float]  # latest among the runs that reached it


def summarise_reach(values: Sequence[Optional[float]]) -> Reach:
    """Median and range of the first crossings; a run that never reached counts as beyond its
    budget.

    So the median is a number only while at least half the runs (the
    upper-middle run for an even count) got there.
    """
    reached = [float(v) for v in values if v is not None]
    censored = np.array([np.inf if v is None else float(v) for v in values])
    median = float(np.median(censored)) if len(censored) else np.inf
    return Reach(
        len(values),
        len(reached),
        median if np.isfinite(median) else None,
        min(reached) if reached else None,
        max(reached) if reached else None,
    )
