"""Parsing `redq sweep`'s command line: seed ranges, grid axes, and the `redq train` options it passes on."""

from __future__ import annotations

from typing import Any, Optional

from redq_cli.algo.config import ConfigError, parse_env_kwargs, parse_widths

# `redq train` options a sweep passes through to every run (grid axes and sweep options are not among them).
PASSTHROUGH = ("start_steps", "batch_size", "hidden", "lr", "gamma", "tau", "buffer_size", "eval_every",
               "eval_episodes", "save_every", "keep", "video_every", "env_kwarg", "device", "precision", "compile",
               "milestone_every", "policy_hidden", "critic_hidden", "policy_delay", "renorm_warmup")


MAX_RUNS = 10_000  # a sweep plans at most this many runs: more is a typo, and planning it would hang


def refuse_too_many(count: int, what: str) -> None:
    if count > MAX_RUNS:
        raise ConfigError(f"{what} gives {count} runs; a sweep plans at most {MAX_RUNS} (split it into several)")


# `redq train` options that a --config file gives a sweep as the sweep's own option (grid axes become a
# one-value axis, a file's `seed` fixes --seeds); every other key passes through to each run.
FILE_KEYS_FOR_SWEEP = {"env": "env", "algo": "algo", "n_critics": "n_critics", "m_subset": "m_subset", "utd": "utd",
                       "alpha": "alpha", "steps": "steps", "seed": "seeds", "threads": "threads",
                       "tensorboard": "tensorboard"}


def apply_config_file(ctx, path, train_command, options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A --config file's train options -> (the sweep's options, pass-through defaults for every run).

    `options` holds the sweep's own option values; a file value replaces one only where the command line
    did not give it, so flags on the command line win here as they do in `redq train --config`.
    """
    from redq_cli.cli.options_file import read_options

    sweep_params = {param.name: param for param in ctx.command.params}
    options, run_defaults = dict(options), {}
    for name, value in read_options(path, train_command).items():
        if name not in FILE_KEYS_FOR_SWEEP:
            run_defaults[name] = value
            continue
        target = FILE_KEYS_FOR_SWEEP[name]
        source = ctx.get_parameter_source(target)
        if source is not None and source.name == "COMMANDLINE":
            continue
        if isinstance(value, list):  # a list in the file is a grid axis: 5,10
            value = ",".join(str(v) for v in value)
        try:
            options[target] = sweep_params[target].process_value(ctx, value)
        except Exception as exc:  # click's BadParameter for a value of the wrong type
            raise ConfigError(f"{path}: bad value {value!r} for {name.replace('_', '-')}: {exc}") from None
    return options, run_defaults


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


def parse_passthrough(train_command, preset: Optional[str], args: list[str],
                      defaults: Optional[dict[str, Any]] = None) -> tuple[Optional[str], dict]:
    """Split the sweep's extra arguments into the preset and `redq train` options for every run.

    Unknown options reach the sweep as plain tokens (the first one may even
    land in the preset argument), so all of them are parsed with train's own
    parser; the one positional it finds (train's ENV slot) is the preset.
    `defaults` (from a --config file) apply where the tokens do not give the option.
    """
    tokens = list(args)
    if preset is not None and preset.startswith("-"):
        tokens, preset = [preset, *tokens], None
    if not tokens and not defaults:
        return preset, {}
    try:
        ctx = train_command.make_context("train", tokens, resilient_parsing=False, default_map=defaults)
    except Exception as exc:  # click usage errors: unknown option, bad value
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        raise ConfigError(f"sweep: {message}") from None
    given = {name: value for name, value in ctx.params.items()
             if (src := ctx.get_parameter_source(name)) is not None and src.name in ("COMMANDLINE", "DEFAULT_MAP")}
    positional = given.pop("env", None)
    if positional is not None:
        if preset is not None:
            raise ConfigError(f"sweep takes one preset, got {preset!r} and {positional!r} (envs go in --env)")
        preset = positional
    refused = sorted(set(given) - set(PASSTHROUGH))
    if refused:
        hints = {"seed": "--seeds", "env": "--env"}
        flags = ", ".join("--" + name.replace("_", "-") + (f" (use {hints[name]})" if name in hints else "")
                          for name in refused)
        raise ConfigError(f"sweep: {flags} cannot pass through to the runs; see `redq sweep --help`")
    return preset, to_config_overrides(given)


def to_config_overrides(given: dict[str, Any]) -> dict[str, Any]:
    out = dict(given)
    for name in ("hidden", "policy_hidden", "critic_hidden"):
        if name in out:
            out[name] = parse_widths(out[name], "--" + name.replace("_", "-"))
    if "env_kwarg" in out:
        out["env_kwargs"] = parse_env_kwargs(list(out.pop("env_kwarg")))
    return out
