"""From `redq train`'s options to a RunConfig: the one path the command line, sweeps, bench and the API share.

The options are RunConfig field names (plus the `hidden` shorthand), given
either as the command line's text (`hidden="256,256"`, `alpha="auto"`,
`env_kwargs=["continuous=true"]`) or as values (`hidden=(256, 256)`,
`alpha=0.2`, `env_kwargs={"continuous": True}`); each goes through its
field's parser (algo/declarations.py), then the env is resolved and the preset
applied. Torch-free: bad options fail before anything heavy is imported.
The Python API (redq_cli/api.py) and `redq train` both call `config_from_options`.
"""

from __future__ import annotations

from typing import Any

from redq_cli.algo.config import FIELD_SPECS, RunConfig, resolve_config
from redq_cli.algo.declarations import SHORTHANDS, OptionSpec
from redq_cli.algo.envs import resolve_env

# name -> spec of every option that sets RunConfig fields: the fields themselves, then the shorthands.
OPTION_SPECS: dict[str, OptionSpec] = {**FIELD_SPECS, **SHORTHANDS}
# The options of `redq bench` (bench=True in their spec): the settings that shape the timed update.
BENCH_SETTINGS = tuple(name for name, spec in OPTION_SPECS.items() if spec.bench)


def parse_options(options: dict[str, Any]) -> dict[str, Any]:
    """Each option's value through its parser (None stays "not given"); names without a spec pass as they are."""
    out = {}
    for name, value in options.items():
        spec = OPTION_SPECS.get(name)
        out[name] = (
            spec.parse(value, spec.long_flag)
            if spec and spec.parse and value is not None
            else value
        )
    return out


def config_from_options(env: str = "lunar", algo: str = "redq", **options: Any) -> RunConfig:
    """The validated RunConfig of `redq train ENV --algo ALGO --option value ...`.

    `env` is an alias or Gymnasium id (its kwargs, plus `env_kwargs`, go to the
    env); `steps` not given (None) is the env's default length; any other
    option not given takes the preset's value. Raises ConfigError with one line.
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
