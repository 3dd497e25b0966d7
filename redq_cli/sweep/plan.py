"""A sweep plan: a TOML file of named parts, each some configurations with their seeds.

A study longer than one working session is easier to run in session-sized
parts: `redq sweep --plan FILE --part NAME` trains one part into the plan's
sweep folder, `redq sweep --plan FILE` all of them, and `redq records progress
RECORDS --plan FILE` says which part is done (sweep/plan_progress.py). A run
of a plan is `redq train` options by their RunConfig field names (as
`redq train --print-config` writes them) plus `seeds`, over the defaults of its
part and of the plan; the file's format is in docs/sweeps-and-plots.md#sweep-plans.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from redq_cli.algo.config import RunConfig
from redq_cli.algo.envs import short_name
from redq_cli.algo.options_to_config import config_from_options
from redq_cli.errors import ConfigError
from redq_cli.sweep.grid import parse_seeds, refuse_too_many, unique_configs

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - the tomli backport, a dependency below 3.11
    import tomli as tomllib

MAX_PLAN_BYTES = 1 << 20  # a plan is a page of text: more is not a plan, and is not read
PLAN_KEYS = ("name", "defaults", "parts")
PART_KEYS = ("name", "about", "defaults", "runs")
# What a run may fix: `redq train`'s options by RunConfig field name (and the `hidden` shorthand);
# the seeds are the run's `seeds`, and the env's id follows from `env`.
RUN_OPTIONS = frozenset(
    {f.name for f in dataclasses.fields(RunConfig)} - {"seed", "env_id"} | {"hidden"}
)


@dataclass(frozen=True)
class PlanRun:
    """One configuration of a part and its seeds; `options` are `redq train` options by field
    name."""

    options: tuple[tuple[str, Any], ...]
    seeds: tuple[int, ...]


@dataclass(frozen=True)
class PlanPart:
    name: str
    about: str
    runs: tuple[PlanRun, ...]


@dataclass(frozen=True)
class SweepPlan:
    path: Path
    name: Optional[str]  # the sweep folder's name; None: <file stem>-<envs>
    parts: tuple[PlanPart, ...]

    def chosen(self, part: Optional[str]) -> tuple[PlanPart, ...]:
        """Every part, or the one named `part` (a ConfigError naming the parts if it has none)."""
        if part is None:
            return self.parts
        found = tuple(p for p in self.parts if p.name == part)
        if not found:
            names = ", ".join(p.name for p in self.parts)
            raise ConfigError(f"the plan {self.path} has no part {part!r} (parts: {names})")
        return found


def _need(value: Any, kind: type, where: str) -> Any:
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise ConfigError(f"{where} must be a {kind.__name__}, got {value!r}")
    return value


def _unknown(keys, known, where: str) -> None:
    extra = sorted(set(keys) - set(known))
    if extra:
        raise ConfigError(f"{where}: unknown keys {', '.join(extra)} (it takes {', '.join(known)})")


def _options(data: Any, where: str) -> dict[str, Any]:
    """A table of run settings, its keys as RunConfig field names (a dash read as an underscore)."""
    return {key.replace("-", "_"): value for key, value in _need(data, dict, where).items()}


def _run(data: Any, defaults: dict[str, Any], where: str) -> PlanRun:
    options = {**defaults, **_options(data, where)}
    if "seeds" not in options:
        raise ConfigError(f'{where} has no seeds (a list like [0, 1] or a range like "0-3")')
    seeds = options.pop("seeds")
    if isinstance(seeds, list) and all(type(s) is int for s in seeds):
        seeds = ",".join(str(s) for s in seeds)
    if not isinstance(seeds, str) or not seeds.strip():
        raise ConfigError(f'{where}: seeds must be a list like [0, 1] or a range like "0-3"')
    try:
        chosen = parse_seeds(seeds)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    unknown = sorted(k for k in options if k not in RUN_OPTIONS)
    if unknown:
        raise ConfigError(
            f"{where}: {', '.join(unknown)} is no `redq train` option a run can fix "
            "(RunConfig field names, as `redq train --print-config` writes them; seeds in seeds)"
        )
    return PlanRun(tuple(options.items()), tuple(chosen))


def load_plan(path: Path) -> SweepPlan:
    """Read and check a plan file; anything wrong with it is one ConfigError line (exit 2)."""
    path = Path(path)
    try:
        if path.is_dir():
            raise ConfigError(f"--plan {path} is a folder, not a plan file")
        with open(path, "rb") as fh:
            raw = fh.read(MAX_PLAN_BYTES + 1)
        if len(raw) > MAX_PLAN_BYTES:
            raise ConfigError(f"--plan {path} is over {MAX_PLAN_BYTES} bytes: not a plan file")
        data = tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"--plan {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read --plan {path}: {exc}") from None
    except (tomllib.TOMLDecodeError, RecursionError, ValueError) as exc:
        raise ConfigError(f"--plan {path} is not valid TOML: {exc}") from None
    _unknown(data, PLAN_KEYS, f"--plan {path}")
    name = _need(data["name"], str, f"{path}: name") if "name" in data else None
    defaults = _options(data.get("defaults", {}), f"{path}: defaults")
    parts = []
    for i, part in enumerate(_need(data.get("parts", []), list, f"{path}: parts")):
        where = f"{path}: parts[{i}]"
        part = _need(part, dict, where)
        _unknown(part, PART_KEYS, where)
        part_name = _need(part.get("name"), str, f"{where}: name")
        where = f"{path}: part {part_name}"
        if not part_name or part_name in (p.name for p in parts):
            raise ConfigError(f"{where}: each part needs a name of its own")
        runs = _need(part.get("runs", []), list, f"{where}: runs")
        own = {**defaults, **_options(part.get("defaults", {}), f"{where}: defaults")}
        parts.append(
            PlanPart(
                part_name,
                _need(part.get("about", ""), str, f"{where}: about"),
                tuple(_run(r, own, f"{where}: runs[{j}]") for j, r in enumerate(runs)),
            )
        )
    if not parts or not any(p.runs for p in parts):
        raise ConfigError(f"--plan {path} has no runs (a [[parts]] table with runs = [...])")
    return SweepPlan(path, name, tuple(parts))


def run_config(run: PlanRun, seed: int, steps: Optional[int], overrides: dict) -> RunConfig:
    """One seed of a plan's configuration, made the way `redq train` makes it; `steps` (--steps)
    replaces the run's own budget and `overrides` (train options passed through) its settings."""
    options = dict(run.options)
    own_steps = options.pop("steps", None)
    try:
        return config_from_options(
            **{**options, "seed": seed, **overrides},
            steps=steps if steps is not None else own_steps,
        )
    except ConfigError as exc:
        shown = " ".join(f"{k}={v}" for k, v in run.options)
        raise ConfigError(
            f"the plan's run {shown} seed={seed} is invalid, nothing was started: {exc}"
        ) from None


def part_configs(
    plan: SweepPlan, steps: Optional[int], overrides: dict, part: Optional[str] = None
) -> list[tuple[str, RunConfig]]:
    """(part name, RunConfig) of every run of the plan's parts (or of the part named), in order."""
    refuse_too_many(
        sum(len(r.seeds) for p in plan.chosen(part) for r in p.runs), f"the plan {plan.path}"
    )
    return [
        (p.name, run_config(run, seed, steps, overrides))
        for p in plan.chosen(part)
        for run in p.runs
        for seed in run.seeds
    ]


def plan_configs(
    plan: SweepPlan, steps: Optional[int], overrides: dict, part: Optional[str] = None
) -> list[RunConfig]:
    """Every run of the plan (or of one part) once, validated before anything starts."""
    return unique_configs([cfg for _, cfg in part_configs(plan, steps, overrides, part)])


def plan_table(plan: SweepPlan, part: Optional[str]) -> list[dict[str, Any]]:
    """The plan's runs as the sweep's manifest.json records them: part, options and seeds."""
    return [
        {"part": p.name, **dict(r.options), "seeds": list(r.seeds)}
        for p in plan.chosen(part)
        for r in p.runs
    ]


def plan_sweep_name(plan: SweepPlan, configs: list[RunConfig]) -> str:
    """The plan's own name, else <file stem>-<envs> (stable, so the same command resumes)."""
    if plan.name:
        return plan.name
    envs = "+".join(dict.fromkeys(short_name(c.env_id) for c in configs))
    return f"{plan.path.stem}-{envs}"
