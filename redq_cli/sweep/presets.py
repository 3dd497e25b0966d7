"""Sweep presets: the report's Table 1, and the study as chapters per env (docs/sweeps-and-plots.md).

A *chapter* is a session-sized part of the study: runs that two workers at
one thread each finish in about one three-hour working period (about 4.5
core-hours). A run longer than that is carried to the next period with
`redq records save` (sweep/records.py) and its chapter spans periods.
`redq sweep study --env lunar --chapter NAME` runs one chapter into the
study's sweep folder; the study is all of its chapters, in the order below
(cheapest decisive ones first).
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
        """The RunConfig fields this configuration fixes (None: the algorithm's preset); all but the critic
        widths and the kernels are grid axes."""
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


@dataclass(frozen=True)
class Chapter:
    """A session-sized part of a study: some seeds of some of its configurations, and what it decides."""

    name: str
    decides: str
    runs: tuple[
        tuple[PresetRun, tuple[int, ...]], ...
    ]  # (configuration, its seeds in this chapter)

    @property
    def entries(self) -> list[PresetRun]:
        return [entry for entry, _ in self.runs]


# Table 1 of the report, with its seed counts.
TABLE1 = (
    PresetRun("sac", 0.05, seeds=4),
    PresetRun("sac", 0.2, seeds=4),
    PresetRun("redq", 0.05, 5, 5, 2, seeds=2),
    PresetRun("redq", 0.2, 5, 5, 2, seeds=2),
    PresetRun("redq", 0.05, 10, 20, 2, seeds=1),
)

# LunarLander: Table 1 at half the report's budget, the fastest configurations at 60k (REDQ N5 G5 reaches a
# trailing-100 return of 200 near 55k), the cheaper ways to REDQ's sample efficiency, and learned alpha.
_SAC_005, _SAC_02 = (
    PresetRun("sac", 0.05, seeds=4, steps=100_000),
    PresetRun("sac", 0.2, seeds=4, steps=100_000),
)
_REDQ_005 = PresetRun("redq", 0.05, 5, 5, 2, seeds=2, steps=100_000)
_REDQ_02 = PresetRun("redq", 0.2, 5, 5, 2, seeds=2, steps=100_000)
_REDQ_N10 = PresetRun("redq", 0.05, 10, 20, 2, seeds=1, steps=60_000)
# DroQ on its fastest implementation here, the same update with dropout masks drawn as dropped positions:
# 1.28x autograd's env steps/s quiet (bench/results/whole-update-droq-quiet-amd-epyc.json)
_DROQ = PresetRun("droq", None, seeds=2, steps=60_000, kernels="sparse-dropout")
_CROSSQ = PresetRun("crossq", None, seeds=2, steps=60_000)
_CROSSQ_256 = PresetRun("crossq", None, seeds=2, steps=60_000, critic_hidden=(256, 256))
_REDQ_AUTO = PresetRun("redq", None, 5, 5, 2, seeds=3, steps=100_000)
_CROSSQ_256_100K = PresetRun("crossq", None, seeds=12, steps=100_000, critic_hidden=(256, 256))
LUNAR_CHAPTERS = (
    Chapter(
        "table1-sac",
        "SAC at both alphas (Table 1's SAC rows, 4 seeds each)",
        ((_SAC_005, (0, 1, 2, 3)), (_SAC_02, (0, 1, 2, 3))),
    ),
    Chapter(
        "table1-redq",
        "REDQ N5 G5 at both alphas: REDQ against SAC, and the alpha effect",
        ((_REDQ_005, (0, 1)), (_REDQ_02, (0, 1))),
    ),
    Chapter(
        "crossq",
        "CrossQ with 1024- and 256-wide critics: REDQ's steps at lower cost?",
        ((_CROSSQ, (0, 1)), (_CROSSQ_256, (0, 1))),
    ),
    Chapter(
        "learned-alpha",
        "REDQ N5 G5 with learned alpha: its seed spread",
        ((_REDQ_AUTO, (0, 1, 2)),),
    ),
    Chapter(
        "table1-n10",
        "REDQ N10 G20 (Table 1's last row; carried over periods)",
        ((_REDQ_N10, (0,)),),
    ),
    Chapter("droq", "DroQ: REDQ's steps at lower cost? (after the speed work)", ((_DROQ, (0, 1)),)),
    # The decisive study: ten seeds of the report's configurations at 100k. New seeds of the same
    # configurations, so their names never collide with the records above; the two alphas alternate
    # seed by seed, so a period that ends early leaves both with as many new seeds.
    Chapter(
        "ten-sac",
        "SAC at both alphas, seeds s4-s9: ten seeds each for the alpha and REDQ verdicts",
        tuple((entry, (seed,)) for seed in range(4, 10) for entry in (_SAC_005, _SAC_02)),
    ),
    # CrossQ-256 at the decisive budget: seeds s2-s11, so no name meets the 60k records of s0 and s1.
    Chapter(
        "ten-crossq256",
        "CrossQ with 256-wide critics, 10 seeds at 100k: REDQ's steps at less cost?",
        ((_CROSSQ_256_100K, tuple(range(2, 12))),),
    ),
    Chapter(
        "ten-redq",
        "REDQ N5 G5 at both alphas, seeds s2-s9: ten seeds each (carried over periods)",
        tuple((entry, (seed,)) for seed in range(2, 10) for entry in (_REDQ_005, _REDQ_02)),
    ),
)

# BipedalWalker: SAC at both alphas at 300k, REDQ N5 G5 alpha=0.05 at 200k (the report: one of its two runs
# learns in under 200k); the REDQ runs are carried over periods.
_B_SAC_005 = PresetRun("sac", 0.05, seeds=2, steps=300_000)
_B_SAC_02 = PresetRun("sac", 0.2, seeds=2, steps=300_000)
_B_REDQ = PresetRun("redq", 0.05, 5, 5, 2, seeds=2, steps=200_000)
BIPEDAL_CHAPTERS = (
    Chapter("sac-0.05", "SAC alpha=0.05, 2 seeds", ((_B_SAC_005, (0, 1)),)),
    Chapter("sac-0.2", "SAC alpha=0.2, 2 seeds", ((_B_SAC_02, (0, 1)),)),
    Chapter(
        "redq",
        "REDQ N5 G5 alpha=0.05, 2 seeds: its seed dependence, Figure 6",
        ((_B_REDQ, (0, 1)),),
    ),
)
STUDY_CHAPTERS = {"LunarLander": LUNAR_CHAPTERS, "BipedalWalker": BIPEDAL_CHAPTERS}


def _entries_of(chapters: tuple[Chapter, ...]) -> tuple[PresetRun, ...]:
    """Each configuration of a study once, with its seed count over all chapters."""
    seeds: dict[PresetRun, set[int]] = {}
    for chapter in chapters:
        for entry, chosen in chapter.runs:
            seeds.setdefault(entry, set()).update(chosen)
    return tuple(entry for entry in seeds)


SWEEP_PRESETS = {"table1": TABLE1, "study": _entries_of(LUNAR_CHAPTERS)}
SWEEP_PRESET_NAMES = tuple(SWEEP_PRESETS)  # the names `redq sweep --preset` takes


def study_chapters(env_short: str) -> tuple[Chapter, ...]:
    """The study's chapters for an env by its short name (LunarLander, BipedalWalker); ConfigError-free: () if none."""
    return STUDY_CHAPTERS.get(env_short, ())


def available_runs(preset: str) -> tuple[list[PresetRun], list[PresetRun]]:
    """(runs of the preset whose algorithm this version has, the others)."""
    entries = SWEEP_PRESETS[preset]
    return [e for e in entries if e.algo in PRESETS], [e for e in entries if e.algo not in PRESETS]
