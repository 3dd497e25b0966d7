"""From `redq train`'s options to a RunConfig: the one path the command line, sweeps, bench and the
API share. An option is a RunConfig field name (or the `hidden` shorthand), given as the flag's
text (`hidden="256,256"`, `alpha="auto"`) or as a value (`hidden=(256, 256)`, `alpha=0.2`).
Torch-free: bad options fail before anything heavy is imported."""

from __future__ import annotations

from typing import Any

from redq_cli.algo.config import RunConfig, field_names, resolve_config
from redq_cli.algo.envs import resolve_env
from redq_cli.algo.option_values import SHORTHANDS, parse

# Every option that sets RunConfig fields: the fields themselves, then the shorthands.
OPTION_NAMES = (*field_names(), *SHORTHANDS)
# The options of `redq bench`: the settings that shape the timed update.
BENCH_SETTINGS = (
    "algo",
    "n_critics",
    "m_subset",
    "utd",
    "policy_hidden",
    "critic_hidden",
    "batch_size",
    "device",
    "threads",
    "precision",
    "compile",
    "kernels",
    "hidden",
)


def long_flag(name: str) -> str:
    """The long flag an option goes by in messages: its name with dashes (--n-critics), but
    --env-kwarg, one pair a flag."""
    return "--env-kwarg" if name == "env_kwargs" else "--" + name.replace("_", "-")


def parse_options(options: dict[str, Any]) -> dict[str, Any]:
    """Each option's value through its parser (None stays "not given"); other names pass as they
    are."""
    return {name: parse(name, value, long_flag(name)) for name, value in options.items()}


def config_from_options(env: str = "lunar", algo: str = "redq", **options: Any) -> RunConfig:
    """The validated RunConfig of `redq train ENV --algo ALGO --option value ...`.

    `env` is an alias or Gymnasium id (its kwargs, plus `env_kwargs`, go to the env); `steps` not
    given (None) is the env's default length; any other option not given takes the preset's value.
    Raises ConfigError with one line.
    """
    values = parse_options(options)
    spec = resolve_env(env, values.pop("env_kwargs", None))
    steps = values.pop("steps", None)
    return resolve_config(
        algo,
        env=spec.name,
        env_id=spec.env_id,
        env_kwargs=spec.kwargs,
        steps=steps if steps is not None else spec.default_steps,
        **values,
    )
