"""Sweep presets: the report's Table 1 and the study of docs/sweeps-and-plots.md, each a list of configurations."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from redq_cli.algo.presets import PRESETS as ALGORITHMS


@dataclass(frozen=True)
class PresetRun:
    """One configuration of a sweep preset: its seeds are 0..seeds-1.

    steps None: the run takes --steps or the env's default length; a number
    is this configuration's own budget (which --steps still replaces).
    """

    algo: str
    alpha: Optional[float]  # None: learned
    n: Optional[int] = None  # N, G, M: None is the algorithm's preset
    g: Optional[int] = None
    m: Optional[int] = None
    seeds: int = 1
    steps: Optional[int] = None

    def settings(self) -> dict[str, Any]:
        """The grid axes this configuration fixes (RunConfig field names; None: the algorithm's preset)."""
        return {"algo": self.algo, "alpha": self.alpha, "n_critics": self.n, "utd": self.g, "m_subset": self.m}

    @staticmethod
    def fixes() -> tuple[str, ...]:
        """Every grid axis a sweep preset fixes: its configurations' settings and the seeds."""
        return (*PresetRun("sac", None).settings(), "seed")


# Table 1 of the report, with its seed counts.
TABLE1 = (
    PresetRun("sac", 0.05, seeds=4),
    PresetRun("sac", 0.2, seeds=4),
    PresetRun("redq", 0.05, 5, 5, 2, seeds=2),
    PresetRun("redq", 0.2, 5, 5, 2, seeds=2),
    PresetRun("redq", 0.05, 10, 20, 2, seeds=1),
)
# The study of docs/sweeps-and-plots.md: Table 1 at half the report's LunarLander budget, the fastest
# configurations at 60k (REDQ N5 G5 reaches a trailing-100 return of 200 near 55k), and learned alpha.
STUDY = (
    PresetRun("sac", 0.05, seeds=4, steps=100_000),
    PresetRun("sac", 0.2, seeds=4, steps=100_000),
    PresetRun("redq", 0.05, 5, 5, 2, seeds=2, steps=100_000),
    PresetRun("redq", 0.2, 5, 5, 2, seeds=2, steps=100_000),
    PresetRun("redq", 0.05, 10, 20, 2, seeds=1, steps=60_000),
    PresetRun("droq", None, seeds=2, steps=60_000),
    PresetRun("crossq", None, seeds=2, steps=60_000),
    PresetRun("redq", None, 5, 5, 2, seeds=3, steps=100_000),
)
SWEEP_PRESETS = {"table1": TABLE1, "study": STUDY}
PRESETS = tuple(SWEEP_PRESETS)


def available_runs(preset: str) -> tuple[list[PresetRun], list[PresetRun]]:
    """(runs of the preset whose algorithm this version has, the others)."""
    entries = SWEEP_PRESETS[preset]
    return [e for e in entries if e.algo in ALGORITHMS], [e for e in entries if e.algo not in ALGORITHMS]
