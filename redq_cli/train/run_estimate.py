"""The cost of a run, printed by `train` and `resume` before the first step.

The same estimate as `sweep --dry-run`: the training steps left over the configuration's rate on
this CPU kind, from the user's rate cache (rate_cache.py), or timed now for a couple of seconds in
this process and cached. The probe runs before the run's trainer is built, and building the trainer
seeds every random stream, so a run trains the same with or without it. A long run's line says how
to pick a cheaper one.
"""

from __future__ import annotations

from typing import Callable

from redq_cli.algo.config import RunConfig
from redq_cli.algo.cost import rate_key
from redq_cli.cpu_kind import cpu_kind
from redq_cli.formatting import now_iso
from redq_cli.train.rate_cache import (
    RATES_FILE,
    read_rates,
    training_steps_left,
    user_cache_dir,
    write_rates,
)

PROBE_SECONDS = 1.5
LONG_RUN_HOURS = 1.0  # past this the line says how to pick a cheaper run


def run_estimate_lines(cfg: RunConfig, done_step: int, warn: Callable[[str], None]) -> list[str]:
    """The lines `train`/`resume` print: the expected hours, and for a long run the cheaper
    choices."""
    steps_left = training_steps_left(cfg, done_step)
    if steps_left == 0:
        return []
    cpu = cpu_kind()["label"]
    file = user_cache_dir() / RATES_FILE
    rates = read_rates(file, cpu)
    key = rate_key(cfg, cfg.threads)
    source = "cached"
    if key not in rates:
        if cfg.compile or cfg.kernels == "compiled":  # its first calls compile for minutes
            return [
                f"expected duration: not known yet ({cpu} has no cached rate for this compiled "
                "configuration; `redq sweep ... --dry-run` times one)"
            ]
        rate = measure(cfg)
        rates[key] = {
            "env_steps_per_s": rate,
            "experiment_id": cfg.experiment_id,
            "measured_at": now_iso(),
        }
        source = "timed now"
        try:
            write_rates(file, cpu, rates)
        except OSError as exc:  # a read-only home is no reason to stop a run
            warn(f"warning: could not cache the rate in {file} ({exc.strerror or exc})")
    rate = rates[key]["env_steps_per_s"]
    hours = steps_left / rate / 3600.0
    threads = "threads automatic" if cfg.threads == 0 else f"{cfg.threads} thread(s)"
    lines = [
        f"expected: about {duration(hours)} of training for {steps_left:,} steps at "
        f"{rate:.3g} env steps/s ({cpu}, {threads}; {source}, {file}; --quiet skips this)"
    ]
    if hours > LONG_RUN_HOURS:
        lines.append("  that is a long run: " + cheaper_choices(cfg))
    return lines


def measure(cfg: RunConfig) -> float:
    from redq_cli.train.bench import (
        training_rate,  # the probe builds an agent: torch is loaded by now
    )

    rate, _ = training_rate(cfg, cfg.threads, PROBE_SECONDS)
    return rate


def duration(hours: float) -> str:
    minutes = round(hours * 60)
    if minutes < 1:
        return "under a minute"
    if minutes < 60:
        return f"{minutes} min"
    return f"{minutes // 60} h {minutes % 60:02d} min"


def cheaper_choices(cfg: RunConfig) -> str:
    """How this run could cost less: SAC's one update per step, a smaller REDQ, fewer steps."""
    choices = []
    if cfg.utd > 1:
        choices.append(f"`--algo sac` does one critic update per env step, not {cfg.utd}")
    if cfg.algo == "redq" and (cfg.utd > 5 or cfg.n_critics > 5):
        choices.append("`-N 5 -G 5` is the report's cheaper REDQ")
    if cfg.steps // 4 > cfg.start_steps:
        choices.append(f"`--steps {cfg.steps // 4}` trains a quarter as long")
    return "; ".join(choices)
