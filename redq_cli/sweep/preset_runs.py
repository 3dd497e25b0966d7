"""Sweep presets: the report's Table 1 as `redq sweep table1` runs it (docs/sweeps-and-plots.md).

A preset is a fixed list of configurations, each with its seed count and, where it has one, its own
step budget; a study of one's own with named parts is a plan file instead (sweep/plan.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from redq_cli.algo.presets import PRESETS


@dataclass(frozen=True)
class PresetRun:
    """One configuration of a sweep preset: its seeds are 0..seeds-1.

    steps None: the run takes --steps or the env's default length; a number
    is this configuration's own budget (which --steps still replaces).
    critic_hidden None: the algorithm's own critic widths (`--critic-hidden` replaces a given one).
    kernels None: the default implementation (`--kernels auto`); a name is the
    one this configuration's runs train on (the fastest measured for it, bench/),
    which `--kernels` still replaces.
    """

    algo: str
    alpha: Optional[float]  # None: learned
    n: Optional[int] = None  # N, G, M: None is the algorithm's preset
    g: Optional[int] = None
    m: Optional[int] = None
    seeds: int = 1
    steps: Optional[int] = None
    critic_hidden: Optional[tuple[int, ...]] = None
    kernels: Optional[str] = None

    def settings(self) -> dict[str, Any]:
        """The RunConfig fields this configuration fixes (None: the algorithm's preset); all but
        the critic widths and the kernels are grid axes."""
        return {
            "algo": self.algo,
            "alpha": self.alpha,
            "n_critics": self.n,
            "utd": self.g,
            "m_subset": self.m,
            "critic_hidden": self.critic_hidden,
            "kernels": self.kernels,
        }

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

SWEEP_PRESETS = {"table1": TABLE1}
SWEEP_PRESET_NAMES = tuple(SWEEP_PRESETS)  # the names `redq sweep --preset` takes


def available_runs(preset: str) -> tuple[list[PresetRun], list[PresetRun]]:
    """(runs of the preset whose algorithm this version has, the others)."""
    entries = SWEEP_PRESETS[preset]
    return [e for e in entries if e.algo in PRESETS], [e for e in entries if e.algo not in PRESETS]
