"""A sweep's grid: seed ranges and comma-list axes, the grid's size limit, and grid points -> RunConfigs."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from typing import Any, Optional

from redq_cli.algo.config import ALGORITHM_FIELDS, RunConfig
from redq_cli.algo.envs import check_env_runs, resolve_env, short_name
from redq_cli.algo.presets import PRESETS as ALGORITHMS
from redq_cli.algo.fields import format_alpha, parse_alpha
from redq_cli.algo.options import config_from_options
from redq_cli.errors import ConfigError
from redq_cli.runs.files import default_run_name
from redq_cli.sweep.presets import SWEEP_PRESETS, PresetRun, available_runs, study_chapters

MAX_RUNS = 10_000  # a sweep plans at most this many runs: more is a typo, and planning it would hang


def refuse_too_many(count: int, what: str) -> None:
    if count > MAX_RUNS:
        raise ConfigError(f"{what} gives {count} runs; a sweep plans at most {MAX_RUNS} (split it into several)")


def parse_seeds(text: Optional[str]) -> list[int]:
    """'0-3' -> [0, 1, 2, 3]; '0,5,9' -> [0, 5, 9]; ranges and lists mix ('0-2,7')."""
    if text is None or not text.strip():
        return [0]
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            a, b = (int(v) for v in part.split("-", 1)) if "-" in part else (int(part), int(part))
        except ValueError:
            raise ConfigError(f"--seeds expects ranges or lists like 0-3 or 0,5,9, got {text!r}") from None
        if b < a:
            raise ConfigError(f"--seeds range {part} ends before it starts")
        refuse_too_many(len(seeds) + b - a + 1, f"--seeds {text}")  # counted before expanding
        seeds.extend(range(a, b + 1))
    if any(s < 0 for s in seeds):
        raise ConfigError(f"--seeds must be non-negative, got {text!r}")
    return list(dict.fromkeys(seeds))


def parse_list(text: Optional[str], flag: str, kind=int) -> list:
    """A comma list for one grid axis; None means "the preset's value"."""
    if text is None or not str(text).strip():
        return [None]
    out = []
    for part in str(text).split(","):
        try:
            out.append(kind(part.strip()))
        except (ValueError, ConfigError) as exc:
            raise ConfigError(f"{flag} expects a comma list, got {text!r} ({exc})") from None
    return out


@dataclass
class GridSpec:
    """The axes of a general sweep; None on an axis means the preset's own value."""

    algos: list[str] = field(default_factory=lambda: ["redq"])
    n_critics: list[Optional[int]] = field(default_factory=lambda: [None])
    m_subsets: list[Optional[int]] = field(default_factory=lambda: [None])
    utds: list[Optional[int]] = field(default_factory=lambda: [None])
    alphas: list[Optional[float]] = field(default_factory=lambda: [None])
    envs: list[str] = field(default_factory=lambda: ["lunar"])
    seeds: list[int] = field(default_factory=lambda: [0])

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["alphas"] = [format_alpha(a) for a in self.alphas]
        return data


def build_grid(algo=None, n=None, m=None, g=None, alpha=None, env=None, seeds=None) -> GridSpec:
    return GridSpec(
        algos=[a.lower() for a in parse_list(algo or "redq", "--algo", str)],
        n_critics=parse_list(n, "-N"), m_subsets=parse_list(m, "-M"), utds=parse_list(g, "-G"),
        alphas=parse_list(alpha, "--alpha", parse_alpha) if alpha else [None],
        envs=parse_list(env or "lunar", "--env", str), seeds=parse_seeds(seeds))


def _config(algo, n, m, g, alpha, env_name, seed, steps, overrides) -> RunConfig:
    """One grid point's RunConfig, made the way `redq train` makes it; an invalid point names itself."""
    try:
        return config_from_options(env_name, algo, n_critics=n, m_subset=m, utd=g, alpha=alpha, seed=seed,
                                   steps=steps, **overrides)
    except ConfigError as exc:
        point = f"algo={algo} N={n or '-'} M={m or '-'} G={g or '-'} alpha={format_alpha(alpha)} env={env_name}"
        raise ConfigError(f"the grid point {point} is invalid, nothing was started: {exc}") from None


def grid_configs(grid: GridSpec, steps: Optional[int], overrides: dict[str, Any]) -> list[RunConfig]:
    """Every combination, validated up front (an M > N point refuses the whole sweep)."""
    axes = (grid.algos, grid.n_critics, grid.m_subsets, grid.utds, grid.alphas, grid.envs, grid.seeds)
    refuse_too_many(math.prod(len(axis) for axis in axes), "this grid")
    configs = [_config(a, n, m, g, al, e, s, steps, overrides) for a, n, m, g, al, e, s in itertools.product(
        grid.algos, grid.n_critics, grid.m_subsets, grid.utds, grid.alphas, grid.envs, grid.seeds)]
    return _unique(configs)


def preset_configs(preset: str, envs: list[str], steps: Optional[int], overrides: dict[str, Any],
                   chapter: Optional[str] = None) -> list[RunConfig]:
    """Every run of a preset on every env (the study: each env's chapters, or the one named `chapter`);
    --steps (steps) replaces each configuration's own budget."""
    return _unique([entry_config(entry, env, seed, steps if steps is not None else entry.steps, overrides)
                    for env, entry, seed in preset_runs(preset, envs, chapter)])


def preset_runs(preset: str, envs: list[str], chapter: Optional[str] = None) -> list[tuple[str, PresetRun, int]]:
    """(env, configuration, seed) of every run of a preset, in its order; a chapter only with the study."""
    if preset != "study":
        if chapter is not None:
            raise ConfigError(f"--chapter is for the study preset, not {preset}")
        entries, _ = available_runs(preset)
        return [(env, e, seed) for env in envs for e in entries for seed in range(e.seeds)]
    runs = []
    for env in envs:
        chapters = study_chapters(short_name(resolve_env(env).env_id))
        if not chapters:
            raise ConfigError(f"the study has no chapters for {env} (it has lunar and bipedal)")
        names = [c.name for c in chapters]
        if chapter is not None and chapter not in names:
            raise ConfigError(f"the study on {env} has no chapter {chapter!r} (chapters: {', '.join(names)})")
        runs += [(env, entry, seed) for c in chapters if chapter in (None, c.name)
                 for entry, seeds in c.runs if entry.algo in ALGORITHMS for seed in seeds]
    return runs


def chapter_of(cfg: RunConfig) -> Optional[str]:
    """The study chapter a run belongs to (by env, algorithm fields and seed), None outside the study."""
    for chapter in study_chapters(short_name(cfg.env_id)):
        for entry, seeds in chapter.runs:
            if cfg.seed in seeds and entry.algo in ALGORITHMS:
                probe = entry_config(entry, cfg.env, cfg.seed, entry.steps, {}).to_json()
                if all(probe[k] == cfg.to_json()[k] for k in ALGORITHM_FIELDS):
                    return chapter.name
    return None


def entry_config(entry: PresetRun, env: str, seed: int, steps: Optional[int], overrides: dict[str, Any]) -> RunConfig:
    """The RunConfig of one preset configuration's seed (its own critic widths, if any, win)."""
    extra = {"critic_hidden": entry.critic_hidden} if entry.critic_hidden is not None else {}
    return _config(entry.algo, entry.n, entry.m, entry.g, entry.alpha, env, seed, steps, {**overrides, **extra})


def _unique(configs: list[RunConfig]) -> list[RunConfig]:
    seen: dict[str, RunConfig] = {}
    for cfg in configs:
        name = default_run_name(cfg)
        if name in seen and seen[name].to_json() != cfg.to_json():
            raise ConfigError(f"two different grid points would share the run folder {name} "
                              f"(e.g. the same env id with different env kwargs); split the sweep")
        seen.setdefault(name, cfg)  # e.g. `--algo sac -N 2` names the preset twice
    return list(seen.values())


def check_envs(configs: list[RunConfig]) -> None:
    """Build and step each env once, as `redq train` does, so bad env settings fail before any run starts."""
    done = set()
    for cfg in configs:
        key = (cfg.env_id, json.dumps(cfg.env_kwargs, sort_keys=True, default=str))
        if key not in done:
            done.add(key)
            check_env_runs(cfg.env_id, cfg.env_kwargs)


def default_sweep_name(kind: str, configs: list[RunConfig]) -> str:
    """Stable for the same grid: Table 1 by its envs; a grid by algos, envs and a hash of its runs.

    The hash leaves out the step count so `--steps` can extend an existing sweep.
    """
    envs = "+".join(dict.fromkeys(short_name(c.env_id) for c in configs))
    if kind in SWEEP_PRESETS:
        return f"{kind}-{envs}"
    algos = "+".join(dict.fromkeys(c.algo for c in configs))
    digest = hashlib.sha1(json.dumps([{k: c.to_json()[k] for k in ALGORITHM_FIELDS} for c in configs],
                                     sort_keys=True, default=str).encode()).hexdigest()[:6]
    return f"sweep-{algos}-{envs}-{digest}"
