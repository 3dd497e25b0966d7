"""How long a sweep will take here, before it runs: `redq sweep ... --dry-run` prints it.

Each distinct configuration (the settings that shape its update, and the
sweep's threads per run) is timed once by a short `redq bench`-style probe
in a child process (train/bench.py `rate_probe`: the trainer's per-step
work on a pre-filled buffer, a few seconds), and the rates are cached in the
sweep folder as rates.json with the CPU's kind (cpu_kind.py); a cache from another
kind is measured again. A run's expected hours are its remaining training steps
over its rate (the random warm-up and the evaluations cost little beside
the updates). With more threads asked for than cores, the rates are scaled
down by the share of the cores a run gets. The wall-clock is the sweep's
runs laid on its workers in plan order, each taking the first free worker.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from redq_cli.algo.config import RunConfig
from redq_cli.algo.cost import rate_key
from redq_cli.cpu_kind import cpu_kind
from redq_cli.errors import RunError
from redq_cli.formatting import now_iso
from redq_cli.sweep.planning import RUNNABLE, PlannedRun
from redq_cli.train.rate_cache import RATES_FILE, read_rates, training_steps_left, write_rates

PROBE_SECONDS = 4.0
Measure = Callable[[RunConfig, int], float]


def cpu_name() -> str:
    """The CPU kind rates are cached under (cpu_kind.py: the model name alone does not tell kinds
    apart)."""
    return cpu_kind()["label"]


def measure_rate(cfg: RunConfig, threads: int) -> float:
    """Env steps per second of `cfg`'s training phase at `threads`, from a child process."""
    code = (
        "import sys; from redq_cli.train.bench import rate_probe; "
        "rate_probe(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, json.dumps(cfg.to_json()), str(threads), str(PROBE_SECONDS)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if proc.returncode != 0:
        raise RunError(
            f"timing {cfg.experiment_id} for the estimate failed: {proc.stderr.strip()[-300:]} "
            "(--no-estimate skips the estimate)"
        )
    return float(json.loads(proc.stdout.strip().splitlines()[-1])["env_steps_per_s"])


@dataclass
class RunEstimate:
    name: str
    hours: float  # expected training hours of what is left of the run
    rate: float  # env steps per second it is expected to train at


@dataclass
class Estimate:
    runs: dict[str, RunEstimate]
    core_hours: float
    wall_hours: float
    cpu: str
    workers: int
    threads: int
    measured: int  # rates timed now (the others came from rates.json)


def cached_rates(sweep_dir: Path, cpu: str) -> dict[str, dict]:
    """rates.json's rates when they were measured on this CPU kind, else none
    (train/rate_cache.py)."""
    return read_rates(sweep_dir / RATES_FILE, cpu)


def estimate_sweep(
    sweep_dir: Path,
    plan: list[PlannedRun],
    workers: int,
    threads: int,
    cores: int,
    measure: Measure = measure_rate,
    say: Callable[[str], None] = print,
    cpu: Optional[str] = None,
) -> Estimate:
    """Expected hours of every run still to train, and the totals (module docstring)."""
    cpu = cpu or cpu_name()
    rates = cached_rates(sweep_dir, cpu)
    todo = [p for p in plan if p.action in RUNNABLE]
    measured = 0
    for p in todo:
        key = rate_key(p.config, threads)
        if key not in rates:
            say(
                f"timing {p.config.experiment_id} on {p.config.env_id} for the estimate "
                f"({threads} thread(s))"
            )
            rates[key] = {
                "env_steps_per_s": measure(p.config, threads),
                "experiment_id": p.config.experiment_id,
                "measured_at": now_iso(),
            }
            measured += 1
    if measured:
        try:  # a cache that cannot be kept costs the next estimate its timing, never this one
            write_rates(sweep_dir / RATES_FILE, cpu, rates)
        except (OSError, RunError) as exc:
            reason = getattr(exc, "strerror", None) or exc
            say(
                f"warning: cannot keep the measured rates in {sweep_dir / RATES_FILE} ({reason}); "
                "the next estimate times them again"
            )
    share = min(1.0, cores / max(1, workers * threads))  # oversubscribed cores slow every run alike
    runs: dict[str, RunEstimate] = {}
    for p in todo:
        rate = rates[rate_key(p.config, threads)]["env_steps_per_s"] * share
        runs[p.name] = RunEstimate(
            p.name, training_steps_left(p.config, p.done_step) / rate / 3600.0, rate
        )
    free = [0.0] * max(1, workers)
    for p in todo:  # list scheduling in plan order: each run takes the first worker to come free
        i = free.index(min(free))
        free[i] += runs[p.name].hours
    return Estimate(
        runs,
        sum(r.hours for r in runs.values()) * threads,
        max(free),
        cpu,
        workers,
        threads,
        measured,
    )


def estimate_lines(est: Estimate) -> list[str]:
    return [
        f"estimate on {est.cpu}, {est.workers} worker(s) x {est.threads} thread(s): "
        f"{est.core_hours:.1f} core-hours, {est.wall_hours:.1f} h wall-clock "
        f"for {len(est.runs)} run(s) "
        f"({RATES_FILE} in the sweep folder; {est.measured} rate(s) timed now)"
    ]
