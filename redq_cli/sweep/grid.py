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
from redq_cli.algo.envs import check_env_runs, short_name
from redq_cli.algo.fields import format_alpha, parse_alpha
from redq_cli.algo.options import config_from_options
from redq_cli.errors import ConfigError
from redq_cli.runs.files import default_run_name
from redq_cli.sweep.presets import SWEEP_PRESETS, available_runs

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


def preset_configs(preset: str, envs: list[str], steps: Optional[int], overrides: dict[str, Any]) -> list[RunConfig]:
    """Every run of a preset on every env; --steps (steps) replaces each configuration's own budget."""
    entries, _ = available_runs(preset)
    configs = [_config(e.algo, e.n, e.m, e.g, e.alpha, env, seed, steps if steps is not None else e.steps,
                       overrides)
               for env in envs for e in entries for seed in range(e.seeds)]
    return _unique(configs)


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
