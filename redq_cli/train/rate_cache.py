"""Measured training rates, cached per CPU kind: what `train`, `resume` and `sweep --dry-run` price
runs with before they start.

A rate is the env steps per second of one configuration's training phase (the settings that shape
its update, and its threads: algo/cost.py `rate_key`), timed by a short probe. `sweep --dry-run`
keeps its rates in the sweep folder; `train` and `resume` keep theirs in the user's cache folder
($REDQ_CACHE_DIR, else $XDG_CACHE_HOME/redq-cli, else ~/.cache/redq-cli), never in a run folder.
A file written on another kind of CPU (cpu_kind.py) is not used.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from redq_cli.errors import RunError
from redq_cli.runs.durable import write_json_atomic
from redq_cli.runs.reading import read_json
from redq_cli.user_cache import user_cache_dir  # noqa: F401 (run_estimate.py imports it from here)

RATES_FILE = "rates.json"
# Rates outside this range are damage, not measurements (a REDQ N10 G20 run does ~5 steps/s).
MIN_RATE, MAX_RATE = 1e-3, 1e7


def is_rate(value: Any) -> bool:
    """A measured rate: a finite number in range, never a bool (JSON `true` is not 1 step/s)."""
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and MIN_RATE <= value <= MAX_RATE
    )


def read_rates(file: Path, cpu: str) -> dict[str, dict]:
    """The file's rates when they were measured on this CPU kind, else none; a damaged entry is left
    out (it is measured again), a damaged file is no cache at all."""
    if not file.is_file() or file.is_symlink():
        return {}
    try:
        data = read_json(file)
    except RunError:
        return {}
    if (
        not isinstance(data, dict)
        or data.get("cpu") != cpu
        or not isinstance(data.get("rates"), dict)
    ):
        return {}
    return {
        key: entry
        for key, entry in data["rates"].items()
        if isinstance(entry, dict) and is_rate(entry.get("env_steps_per_s"))
    }


def write_rates(file: Path, cpu: str, rates: dict[str, dict]) -> None:
    file.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(file, {"cpu": cpu, "rates": rates})


def training_steps_left(cfg, done_step: int) -> int:
    """The env steps a run has left to train from `done_step`; the random warm-up's steps cost about
    nothing beside the updates, so they are not counted."""
    return max(0, cfg.steps - max(done_step, cfg.start_steps))
