"""A sweep's grid: seed ranges and comma-list axes, the grid's size limit, and grid points ->
RunConfigs."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from typing import Any, Optional

from redq_cli.algo.config import RunConfig
from redq_cli.algo.envs import check_env_runs, short_name
from redq_cli.algo.field_roles import ALGORITHM_FIELDS
from redq_cli.algo.options_to_config import config_from_options
from redq_cli.errors import ConfigError
from redq_cli.runs.folders import default_run_name
from redq_cli.sweep.axes import AXES
from redq_cli.sweep.axes import AXIS_SPECS as _AXIS_SPECS
from redq_cli.sweep.preset_runs import SWEEP_PRESETS, PresetRun, available_runs

MAX_RUNS = (
    10_000  # a sweep plans at most this many runs: more is a typo, and planning it would hang
)


def refuse_too_many(count: int, what: str) -> None:
    if count > MAX_RUNS:
        raise ConfigError(
            f"{what} gives {count} runs; a sweep plans at most {MAX_RUNS} (split it into several)"
        )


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
            raise ConfigError(
                f"--seeds expects ranges or lists like 0-3 or 0,5,9, got {text!r}"
            ) from None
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


# The grid's axes are sweep/axes.py's AXES.
# How the sweep's text becomes an axis's values where a comma list of the field's type is not it.
AXIS_PARSERS = {"seed": parse_seeds}


def axis_flag(name: str) -> str:
    spec, _ = _AXIS_SPECS[name]
    return spec.axis_flag or spec.long_flag


def axis_values(name: str, text: Optional[str]) -> list:
    """One axis's values from its text on the sweep's command line; [None] ("not given") without
    one."""
    if name in AXIS_PARSERS:
        return AXIS_PARSERS[name](text) if text is not None and str(text).strip() else [None]
    spec, hint = _AXIS_SPECS[name]
    kind = (
        (lambda part: spec.parse(part, axis_flag(name)))
        if spec.parse
        else {"int": int, "float": float}.get(str(hint), str)
    )
    return parse_list(text, axis_flag(name), kind)


def point_label(point: dict[str, Any]) -> str:
    """'env=lunar algo=redq N=- M=- G=- alpha=auto seed=0': a grid point as the sweep's flags name
    it."""

    def label(name: str) -> str:
        short = [flag[1:] for flag in _AXIS_SPECS[name][0].flags if len(flag) == 2]
        return short[0] if short else name

    def shown(name: str, value: Any) -> str:
        spec = _AXIS_SPECS[name][0]
        return spec.show(value) if spec.show else "-" if value is None else str(value)

    return " ".join(f"{label(name)}={shown(name, value)}" for name, value in point.items())


@dataclass
class GridSpec:
    """The axes of a general sweep, field name -> values; None on an axis means "not given" there
    (the preset's or the field's own value)."""

    axes: dict[str, list] = field(default_factory=lambda: {name: [None] for name in AXES})

    def points(self) -> list[dict[str, Any]]:
        names = list(self.axes)
        return [dict(zip(names, values)) for values in itertools.product(*self.axes.values())]

    def to_json(self) -> dict[str, Any]:
        return {
            name: [_AXIS_SPECS[name][0].text(v) for v in values]
            for name, values in self.axes.items()
        }


def build_grid(axes: dict[str, Optional[str]]) -> GridSpec:
    """The grid of the sweep's axis options (field name -> comma text or None)."""
    unknown = sorted(set(axes) - set(AXES))
    if unknown:
        raise ValueError(f"not grid axes: {unknown}")
    return GridSpec({name: axis_values(name, axes.get(name)) for name in AXES})


def _config(point: dict[str, Any], steps: Optional[int], overrides: dict[str, Any]) -> RunConfig:
    """One grid point's RunConfig, made the way `redq train` makes it; an invalid point names
    itself."""
    given = {name: value for name, value in point.items() if value is not None}
    # a train option passed through replaces what a preset configuration fixes beside its axes
    # (widths, kernels)
    try:
        return config_from_options(**{**given, **overrides}, steps=steps)
    except ConfigError as exc:
        raise ConfigError(
            f"the grid point {point_label(point)} is invalid, nothing was started: {exc}"
        ) from None


def grid_configs(
    grid: GridSpec, steps: Optional[int], overrides: dict[str, Any]
) -> list[RunConfig]:
    """Every combination, validated up front (an M > N point refuses the whole sweep)."""
    refuse_too_many(math.prod(len(values) for values in grid.axes.values()), "this grid")
    return unique_configs([_config(point, steps, overrides) for point in grid.points()])


def preset_configs(
    preset: str,
    envs: list[str],
    steps: Optional[int],
    overrides: dict[str, Any],
    free_axes: Optional[GridSpec] = None,
) -> list[RunConfig]:
    """Every run of a preset on every env, crossed with `free_axes` (the axes other than env it does
    not fix, when given); --steps (steps) replaces each configuration's own budget."""
    points = free_axes.points() if free_axes is not None else [{}]
    return unique_configs(
        [
            entry_config(
                entry, env, seed, steps if steps is not None else entry.steps, overrides, point
            )
            for env, entry, seed in preset_runs(preset, envs)
            for point in points
        ]
    )


def preset_runs(preset: str, envs: list[str]) -> list[tuple[str, PresetRun, int]]:
    """(env, configuration, seed) of every run of a preset, in its order."""
    entries, _ = available_runs(preset)
    return [(env, e, seed) for env in envs for e in entries for seed in range(e.seeds)]


def entry_config(
    entry: PresetRun,
    env: str,
    seed: int,
    steps: Optional[int],
    overrides: dict[str, Any],
    point: Optional[dict[str, Any]] = None,
) -> RunConfig:
    """The RunConfig of one preset configuration's seed (crossed with a point of the free axes, if
    any)."""
    return _config(
        {"env": env, **(point or {}), **entry.settings(), "seed": seed}, steps, overrides
    )


def unique_configs(configs: list[RunConfig]) -> list[RunConfig]:
    seen: dict[str, RunConfig] = {}
    for cfg in configs:
        name = default_run_name(cfg)
        if name in seen and seen[name].to_json() != cfg.to_json():
            raise ConfigError(
                f"two different grid points would share the run folder {name} "
                f"(e.g. the same env id with different env kwargs); split the sweep"
            )
        seen.setdefault(name, cfg)  # e.g. `--algo sac -N 2` names the preset twice
    return list(seen.values())


def check_envs(configs: list[RunConfig]) -> None:
    """Build and step each env once, as `redq train` does, so bad env settings fail before any run
    starts."""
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
    records = (c.to_json() for c in configs)  # once per run: a 10,000-run grid is named in a moment
    digest = hashlib.sha1(
        json.dumps(
            [{k: r[k] for k in ALGORITHM_FIELDS} for r in records], sort_keys=True, default=str
        ).encode()
    ).hexdigest()[:6]
    return f"sweep-{algos}-{envs}-{digest}"
