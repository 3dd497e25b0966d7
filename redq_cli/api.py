"""The Python API: train a run, load its policy, evaluate it, and read runs' curves, from a script
or a notebook.

    from redq_cli import api

    run = api.train("Pendulum-v1", "sac", steps=5000, seed=1, runs_dir="runs")
    policy = api.load_policy(run, "best")            # callable: observation(s) -> action(s)
    report = api.evaluate(run, episodes=10)          # the numbers `redq eval` prints
    records = api.load_runs("runs")                  # what `redq ls` lists, with the CSV curves

Each function runs the code of the matching command, not a copy of it:
`train` -> `redq train` (train_config, then train/session.py's start_run),
`load_policy` -> the loader of `redq eval`, `render` and `watch`
(analysis/policy.py), `evaluate` -> `redq eval` (analysis/evaluation.py),
`load_runs` -> `redq ls` (analysis/listing.py), `load_curves` -> the series
`redq plot` draws. Bad input raises ConfigError (or RunError for a run folder
or checkpoint problem) with the message the command would print.

Importing this module imports neither torch nor gymnasium (the command line
builds its train config through `train_config` before torch is loaded); they
load on the first call that needs them. See docs/python-api.md.
"""

from __future__ import annotations

import functools
import inspect
import os
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Optional, Union

import numpy as np

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.envs import check_env_runs
from redq_cli.algo.options_to_config import config_from_options
from redq_cli.analysis.curves import curve_smoothing, run_series
from redq_cli.analysis.listing import RunRecord
from redq_cli.analysis.listing import load_runs as read_runs
from redq_cli.checks import conforms, described, is_integer, is_step_text
from redq_cli.errors import RunError

if TYPE_CHECKING:
    from redq_cli.analysis.evaluation import EvalReport
    from redq_cli.analysis.policy import Policy

__all__ = [
    "ConfigError",
    "RunError",
    "TrainedRun",
    "RunCurve",
    "Policy",
    "EvalReport",
    "RunRecord",
    "train_config",
    "train",
    "load_policy",
    "evaluate",
    "load_runs",
    "load_curves",
]


@dataclass(frozen=True)
class TrainedRun:
    """What `train` returns: the run folder and how the session ended (as `redq train`'s last lines
    say)."""

    run_dir: Path
    config: RunConfig
    step: int  # environment steps done (less than config.steps when interrupted)
    episodes: int
    last100: Optional[
        float
    ]  # mean return of the last 100 training episodes (None before the first)
    best_eval: Optional[float]  # best periodic evaluation mean (None without evaluations)
    train_hours: float  # training time, excluding any time the run was stopped
    interrupted: (
        bool  # True when Ctrl-C or a signal stopped it early (resume with `redq resume RUN`)
    )


RunLike = Union[str, "os.PathLike[str]", TrainedRun]


@dataclass(frozen=True)
class RunCurve:
    """One run's learning curve as `redq plot` draws it: x (steps or training hours) against a
    trailing mean."""

    run: RunRecord
    metric: str  # "train" (episodes.csv returns) or "eval" (evals.csv means)
    x_axis: str  # "steps" or "time" (hours)
    smooth: int  # window of the trailing mean (episodes or evaluations)
    x: np.ndarray
    y: np.ndarray


def checked_arguments(fn):
    """Check each argument of an API call against the function's annotations before anything runs,
    by the rules of redq_cli/checks.py (a bool is not an int, 300.5 is not an int): a wrong type is
    a ConfigError naming the argument, never a TypeError or AttributeError from deep inside.
    `**options` are checked by the config they build (RunConfig's field types), `checkpoint` by
    `_checkpoint` (the command's message)."""
    signature = inspect.signature(fn)
    hints: dict[str, Any] = {}

    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        if not hints:
            hints.update(typing.get_type_hints(fn, localns={"Policy": Any, "EvalReport": Any}))
        try:
            bound = signature.bind(*args, **kwargs)
        except TypeError as exc:
            raise ConfigError(f"{fn.__name__}(): {exc}") from None
        for name, value in bound.arguments.items():
            if (
                signature.parameters[name].kind is inspect.Parameter.VAR_KEYWORD
                or name in OWN_CHECKS
            ):
                continue
            if not conforms(value, hints[name]):
                raise ConfigError(
                    f"{fn.__name__}(): {name} must be {described(hints[name])}, got {value!r}"
                )
        return fn(*args, **kwargs)

    return call


OWN_CHECKS = ("checkpoint",)


@checked_arguments
def train_config(
    env: str = "lunar",
    algo: str = "redq",
    *,
    env_kwargs: Optional[Union[dict[str, Any], list[str]]] = None,
    **options: Any,
) -> RunConfig:
    """The validated RunConfig `redq train ENV --algo ALGO` builds from the same options; nothing is
    trained.

    `options` are RunConfig fields under their own names (steps, seed, n_critics, utd, alpha, lr,
    ...; `hidden` sets policy and critic widths together); a field left out takes the algorithm
    preset's value or `redq train`'s default, `steps` the env's default. `alpha` may be a number or
    "auto"; widths a tuple of ints or text like "256,256". Raises ConfigError on a bad value or
    unknown name; builds the env and takes one step, as `redq train` does (through this function)
    before it creates anything.
    """
    if "env_id" in options:
        raise ConfigError("env_id follows from the first argument of train (env), not an option")
    cfg = config_from_options(env, algo, env_kwargs=env_kwargs, **options)
    check_env_runs(cfg.env_id, cfg.env_kwargs)
    return cfg


@checked_arguments
def train(
    env: str = "lunar",
    algo: str = "redq",
    *,
    steps: Optional[int] = None,
    seed: int = 0,
    runs_dir: Union[str, "os.PathLike[str]"] = "runs",
    name: Optional[str] = None,
    quiet: bool = True,
    env_kwargs: Optional[Union[dict[str, Any], list[str]]] = None,
    **options: Any,
) -> TrainedRun:
    """Train a new run, as `redq train` does, into runs_dir/<name> (default
    `<expid>-<Env>-s<seed>`).

    Options are those of `train_config`. An existing folder is never reused: a -1, -2, ... suffix is
    added. `quiet=False` shows the command's progress display and lines. Ctrl-C stops after the
    current step and saves a checkpoint (`interrupted` is then True); call it from the main thread,
    which receives the signals. Like `redq train`, the session sets process-wide torch settings
    (threads, memory reuse) for the rest of the process.
    """
    cfg = train_config(env, algo, env_kwargs=env_kwargs, steps=steps, seed=seed, **options)
    from redq_cli.train.session import start_run

    result = start_run(cfg, Path(runs_dir), name, quiet=quiet, out=print if not quiet else _silent)
    return TrainedRun(
        run_dir=result.run_dir,
        config=cfg,
        step=result.step,
        episodes=result.episodes,
        last100=result.last100,
        best_eval=result.best_eval,
        train_hours=result.train_time_s / 3600,
        interrupted=result.interrupted,
    )


@checked_arguments
def load_policy(
    run: RunLike, checkpoint: Union[str, int] = "latest", *, device: str = "cpu"
) -> "Policy":
    """A run's saved policy, as `redq eval`, `render` and `watch` load it (analysis/policy.py).

    checkpoint: "latest" (falls back, with a warning on stderr, to the previous complete checkpoint
    when the newest is damaged), "best" (the best periodic evaluation's), or a step number (exactly
    that one; RunError listing the available steps when there is none). Only config.json, meta.json
    and state.pt inside the run folder are read, tensors only. The result is callable:
    `policy(obs, deterministic=True) -> action` in the env's bounds, for one observation or a batch;
    it has `.config` (RunConfig), `.step`, `.episode`, `.checkpoint`, `.observation_space`,
    `.action_space`, `.network` (the torch module, actions in [-1, 1]) and `.critics`.
    """
    from redq_cli.analysis.policy import load_policy as load

    return load(_run_dir(run), _checkpoint(checkpoint), device=device)


@checked_arguments
def evaluate(
    run: RunLike,
    checkpoint: Union[str, int] = "latest",
    episodes: int = 20,
    seed: Optional[int] = None,
    stochastic: bool = False,
    bias: bool = False,
    max_steps: Optional[int] = None,
    record: bool = False,
) -> "EvalReport":
    """Score a run's saved policy over seeded episodes: the function `redq eval` runs.

    Episode i resets with seed 10_000_000 + 1000 * seed + i (seed: the run's own by default, so the
    training evaluations' episodes come back). `bias=True` adds the critics' normalised Q bias.
    `report.summary()` gives mean/std/min/max return, mean length and the solved share;
    `report.to_json()` the document `redq eval --json` prints. With `record=True` the result is also
    appended to the run's eval_results.jsonl, as the command does: for a published record or a
    run folder that is not writable, to redq-output/<run name>/eval_results.jsonl under the
    current folder.
    """
    from redq_cli.analysis.evaluation import append_result, evaluate_run, results_file, results_line

    run_dir = _run_dir(run)
    report = evaluate_run(
        run_dir, _checkpoint(checkpoint), episodes, seed, stochastic, bias, max_steps
    )
    if record:
        folder, name = results_file(run_dir, note=_silent)
        append_result(folder, results_line(report), name)
    return report


@checked_arguments
def load_runs(
    paths: Union[str, "os.PathLike[str]", Iterable[Union[str, "os.PathLike[str]"]]] = "runs",
    *,
    keep_damaged: bool = False,
) -> list[RunRecord]:
    """Every run under one folder or several (run folders or folders of runs, sweeps included), as
    records.

    The reader `redq ls` and `redq plot` use: each RunRecord has `.config` and `.status` (dicts),
    `.episodes` / `.evals` (numpy columns of episodes.csv / evals.csv), and `.last100`,
    `.best_eval`, `.step_done`, `.train_hours`, `.state`, ... A damaged run is left out with a
    warning on stderr, or kept with `.damage` set when keep_damaged (as `redq ls` lists it).
    """
    return read_runs(_paths(paths), keep_damaged=keep_damaged)


@checked_arguments
def load_curves(
    paths: Union[str, "os.PathLike[str]", Iterable[Union[str, "os.PathLike[str]"]]] = "runs",
    metric: str = "train",
    x_axis: str = "steps",
    smooth: Optional[int] = None,
) -> list[RunCurve]:
    """Each run's learning curve as `redq plot` draws it (before averaging over seeds).

    metric "train" (training episode returns, trailing mean over `smooth` episodes, default 100) or
    "eval" (evaluation means, default no smoothing); x_axis "steps" or "time" (training hours). A
    curve is held at its last value out to the step (or hour) the run reached. Average seeds with
    `redq_cli.analysis.curves.aggregate([(c.x, c.y) for c in curves])`.
    """
    window = curve_smoothing(metric, x_axis, smooth)
    curves = []
    for record in load_runs(paths):
        x, y = run_series(record, metric, x_axis, window)
        curves.append(RunCurve(record, metric, x_axis, window, x, y))
    return curves


def __getattr__(name: str) -> Any:
    """`api.Policy` and `api.EvalReport`, the classes `load_policy` and `evaluate` return, imported
    (with torch) only when asked for, so that importing this module stays light."""
    if name == "Policy":
        from redq_cli.analysis.policy import Policy

        return Policy
    if name == "EvalReport":
        from redq_cli.analysis.evaluation import EvalReport

        return EvalReport
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---------------------------------------------------------------------------- argument helpers


def _silent(*_args: Any, **_kwargs: Any) -> None:
    """`out` for a quiet session: the API returns what the command would print."""


def _run_dir(run: RunLike) -> Path:
    if isinstance(run, TrainedRun):
        return run.run_dir
    if isinstance(run, (str, os.PathLike)):
        return Path(run)
    raise ConfigError(f"run must be a run folder path or a TrainedRun, got {type(run).__name__}")


def _checkpoint(checkpoint: Union[str, int]) -> str:
    """'latest', 'best' or a step number (int or digits) as the checkpoint store takes it."""
    if is_integer(checkpoint) and checkpoint >= 0:
        return str(checkpoint)
    if isinstance(checkpoint, str) and (
        checkpoint in ("latest", "best") or is_step_text(checkpoint)
    ):
        return checkpoint
    raise ConfigError(f"checkpoint must be 'latest', 'best' or a step number, got {checkpoint!r}")


def _paths(
    paths: Union[str, "os.PathLike[str]", Iterable[Union[str, "os.PathLike[str]"]]],
) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        return [Path(paths)]
    paths = list(paths)
    bad = [p for p in paths if not isinstance(p, (str, os.PathLike))]
    if bad:
        raise ConfigError(
            f"paths must be run folders or folders of runs (str or Path), got {bad[0]!r}"
        )
    return [Path(p) for p in paths]
