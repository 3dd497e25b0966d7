"""`redq plot`'s summary table: one row per env and configuration, rich, Markdown or one JSON
document.

Per row: the final return of each run (its last smoothed training return,
or its last evaluation mean with --metric eval), their mean with the
figure's band, their interquartile mean with a bootstrap interval, the
probability of improvement over a baseline configuration, steps and
training hours until each threshold was first reached, the training hours,
and the threads and machine the runs trained with (hours compare only
between runs trained alike). With several envs, pooled rows follow: scores
normalised between a uniform random policy (0) and the env's solve
threshold (1), with intervals stratified over the envs. The statistics are
in stats.py, the table's cells, Markdown, rich and JSON in summary_table.py.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

from redq_cli.algo.config import ConfigError
from redq_cli.algo.envs import RANDOM_POLICY_RETURNS, reward_threshold
from redq_cli.analysis.curves import band_of, first_crossing, run_series
from redq_cli.analysis.listing import RunRecord
from redq_cli.analysis.stats import (
    Estimate,
    Reach,
    improvement_estimate,
    iqm_estimate,
    normalise,
    summarise_reach,
)
from redq_cli.errors import Warn

DEFAULT_BASELINE = "SAC_alpha0.2"
POOLED_ENV = "all envs, normalised"


@dataclass
class ThresholdReach:
    threshold: float
    steps: Reach
    hours: Reach
    per_run: list[dict[str, Any]]  # run, step, hours, lowest_after (None: not reached)


@dataclass
class SummaryRow:
    env_id: str  # POOLED_ENV for a pooled row
    experiment_id: str
    runs: list[str]
    finals: list[float]  # per run, in the order of `runs` (normalised in a pooled row)
    iqm: Estimate
    improvement: Optional[
        Estimate
    ]  # over the baseline; None for the baseline itself or without one
    is_baseline: bool = False
    final_band: Optional[tuple[float, float, float]] = None  # mean, lo, hi (not in pooled rows)
    reaches: list[ThresholdReach] = field(default_factory=list)
    hours: list[float] = field(default_factory=list)  # measured train hours
    predicted_hours: list[float] = field(
        default_factory=list
    )  # on the rate clock (`plot --rates`), else empty
    setups: list[dict[str, Any]] = field(default_factory=list)
    envs: list[str] = field(default_factory=list)  # pooled rows: the envs behind it


# ---------------------------------------------------------------------------- per run


def final_return(run: RunRecord, metric: str, smooth: int) -> float:
    """The last point of the run's plotted curve (trailing-`smooth` training return, or eval
    mean)."""
    _, y = run_series(run, metric, "steps", smooth)
    return float(y[-1])


def first_reach(
    run: RunRecord, metric: str, smooth: int, threshold: float
) -> dict[str, Optional[float]]:
    """Where the run's curve first reaches the threshold (step, training hours) and the lowest it
    fell from there on (lowest_after: the report's "later less stable" as one number); all None if
    never reached."""
    steps, y = run_series(run, metric, "steps", smooth)
    hours, _ = run_series(run, metric, "time", smooth)
    step = first_crossing(steps, y, threshold)
    lowest = None if step is None else float(np.min(np.asarray(y)[np.asarray(steps) >= step]))
    return {"step": step, "hours": first_crossing(hours, y, threshold), "lowest_after": lowest}


def run_setups(run: RunRecord) -> list[dict[str, Any]]:
    """Threads and machine of each training session (status.json); older runs recorded only the
    thread setting."""
    sessions = run.status.get("sessions")
    found = [
        s["machine"]
        for s in (sessions if isinstance(sessions, list) else [])
        if isinstance(s, dict) and isinstance(s.get("machine"), dict)
    ]
    if found:
        return found
    threads = run.config.get("threads")
    return [{"threads": threads if threads else None, "host": None, "cpu": None, "cores": None}]


# ---------------------------------------------------------------------------- the rows


def resolve_baseline(
    groups: dict[str, dict[str, list[RunRecord]]], baseline: Optional[str]
) -> Optional[str]:
    """The given configuration (which must exist), else SAC_alpha0.2 when present, else none."""
    known = {exp for configs in groups.values() for exp in configs}
    if baseline is None:
        return DEFAULT_BASELINE if DEFAULT_BASELINE in known else None
    if baseline not in known:
        raise ConfigError(
            f"--baseline {baseline!r} is not among the configurations plotted "
            f"({', '.join(sorted(known))})"
        )
    return baseline


def check_thresholds(thresholds: Optional[list[float]]) -> None:
    for t in thresholds or []:
        if not math.isfinite(t):
            raise ConfigError(f"--threshold must be a finite return, got {t}")


def env_thresholds(env_id: str, thresholds: Optional[list[float]]) -> list[float]:
    """The --threshold values if given, else the env's solve threshold (none for e.g. Pendulum)."""
    if thresholds:
        return list(thresholds)
    solved = reward_threshold(env_id)
    return [] if solved is None else [float(solved)]


def summarize(
    groups,
    metric: str,
    smooth: int,
    band: str,
    baseline: Optional[str],
    thresholds: Optional[list[float]],
) -> list[SummaryRow]:
    rows = []
    for env_id, configs in groups.items():
        finals = {
            exp: [final_return(r, metric, smooth) for r in runs] for exp, runs in configs.items()
        }
        for exp_id, runs in configs.items():
            values = finals[exp_id]
            lo, hi = band_of(np.array(values)[:, None], band)
            improvement = None
            if baseline in finals and exp_id != baseline:
                improvement = improvement_estimate([(values, finals[baseline])])
            setups = [s for r in runs for s in run_setups(r)]
            rows.append(
                SummaryRow(
                    env_id,
                    exp_id,
                    [r.name for r in runs],
                    values,
                    iqm_estimate([values]),
                    improvement,
                    is_baseline=exp_id == baseline,
                    final_band=(float(np.mean(values)), float(lo[0]), float(hi[0])),
                    reaches=[
                        threshold_reach(runs, metric, smooth, t)
                        for t in env_thresholds(env_id, thresholds)
                    ],
                    hours=[r.train_hours for r in runs if r.train_hours is not None],
                    predicted_hours=[
                        r.predicted_hours for r in runs if r.predicted_hours is not None
                    ],
                    setups=list({json.dumps(s, sort_keys=True): s for s in setups}.values()),
                )
            )
    return rows


def threshold_reach(
    runs: list[RunRecord], metric: str, smooth: int, threshold: float
) -> ThresholdReach:
    per_run = [{"run": r.name, **first_reach(r, metric, smooth, threshold)} for r in runs]
    return ThresholdReach(
        threshold,
        summarise_reach([p["step"] for p in per_run]),
        summarise_reach([p["hours"] for p in per_run]),
        per_run,
    )


def pooled_rows(rows: list[SummaryRow], baseline: Optional[str], warn: Warn) -> list[SummaryRow]:
    """Per configuration run in two or more envs: normalised scores pooled, intervals stratified by
    env."""
    envs = list(dict.fromkeys(r.env_id for r in rows))
    if len(envs) < 2:
        return []
    usable = [e for e in envs if e in RANDOM_POLICY_RETURNS and reward_threshold(e) is not None]
    left_out = [e for e in envs if e not in usable]
    if left_out:
        warn(
            f"note: {', '.join(left_out)} left out of the pooled rows (no random-policy return or "
            "solve "
            "threshold recorded for it)"
        )
    scores: dict[str, dict[str, np.ndarray]] = {}
    for r in rows:
        if r.env_id in usable:
            scores.setdefault(r.experiment_id, {})[r.env_id] = normalise(
                r.finals, RANDOM_POLICY_RETURNS[r.env_id], float(reward_threshold(r.env_id))
            )
    pooled = []
    for exp_id, by_env in scores.items():
        if len(by_env) < 2:
            continue
        base = scores.get(baseline, {}) if baseline else {}
        shared = [(by_env[e], base[e]) for e in by_env if e in base]
        improvement = improvement_estimate(shared) if shared and exp_id != baseline else None
        names = [
            n for r in rows if r.experiment_id == exp_id and r.env_id in by_env for n in r.runs
        ]
        values = [
            float(v) for e in by_env for v in by_env[e]
        ]  # in the order of `names` (rows are by env)
        pooled.append(
            SummaryRow(
                POOLED_ENV,
                exp_id,
                names,
                values,
                iqm_estimate(list(by_env.values())),
                improvement,
                is_baseline=exp_id == baseline,
                envs=list(by_env),
            )
        )
    return pooled
