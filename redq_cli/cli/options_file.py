"""Hyperparameter files: `redq train --config FILE.toml`, `--print-config`, `redq sweep --config`.

A file holds `redq train` options under their long flag names (`n-critics = 5`,
`start-steps = 2000`, `hidden = [256, 256]`, `env-kwarg = ["enable_wind=true"]`). The CLI hands
them to click as the command's default map, so a flag given on the command line always wins and
every value goes through the same type checks as the flag itself.
"""

from __future__ import annotations

import difflib
import os
import select
import stat
import sys
import time
import typing
from pathlib import Path
from typing import Any

import tomli_w

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.checks import need_type
from redq_cli.cli.flags import OPTIONS as OPTION_SPECS
from redq_cli.errors import NotRegularFile, first_line
from redq_cli.runs.paths import open_regular

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser as a package
    import tomli as tomllib

MAX_OPTIONS_BYTES = 2**20
PIPE_WAIT_S = 10.0  # a process substitution's writer has long finished by then
# The declared type of each RunConfig field an option sets (Optional[X] as X), and the session's
# switches.
FIELD_TYPES = {
    name: next((a for a in typing.get_args(hint) if a is not type(None)), hint)
    for name, hint in typing.get_type_hints(RunConfig).items()
}
SWITCHES = ("quiet", "tensorboard", "track")
# Options that make no sense inside the file they would name.
NOT_IN_FILES = ("config", "print_config")
# RunConfig fields `--print-config` writes, each under its long flag name: every field with a flag
# except ENV (written first) and --env-kwarg (written as typed: the alias's own kwargs are implied
# by ENV).
PRINTED_FIELDS = tuple(
    name
    for name, spec in OPTION_SPECS.items()
    if spec.flags and not spec.multiple and hasattr(RunConfig, name)
)
# Keys whose flag takes one text its parser splits (hidden = [256, 256] is the flag's 256,256).
JOINED_KEYS = tuple(
    spec.long_flag[2:] for spec in OPTION_SPECS.values() if spec.takes_text and not spec.multiple
)


def long_flag_names(command) -> dict[str, str]:
    """File key (long flag without dashes, or an argument's name) -> click parameter name."""
    keys: dict[str, str] = {}
    for param in command.params:
        if param.name in NOT_IN_FILES:
            continue
        flags = [opt[2:] for opt in getattr(param, "opts", []) if opt.startswith("--")]
        for key in flags or [param.name.replace("_", "-")]:
            keys[key] = param.name
    return keys


def read_options(path: Path, command) -> dict[str, Any]:
    """The file's options as {parameter name: value}; a key `command` has no long flag for is an
    error."""
    path = Path(path)
    try:
        data = tomllib.loads(read_small_file(path).decode("utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    except (
        RecursionError,
        ValueError,
    ) as exc:  # nested too deep; an integer of more than 4300 digits
        raise ConfigError(f"{path} is not a usable TOML file ({first_line(exc, 120)})") from None
    keys = long_flag_names(command)
    options: dict[str, Any] = {}
    for key, value in data.items():
        if key not in keys:
            near = difflib.get_close_matches(key, list(keys), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ConfigError(
                f"{path}: unknown key {key!r}{hint}; keys are the long option names of "
                f"`redq {command.name}`, e.g. n-critics, start-steps"
            )
        options[keys[key]] = _flag_value(path, key, _checked_type(path, key, keys[key], value))
    return options


def _checked_type(path: Path, key: str, name: str, value: Any) -> Any:
    """A TOML number or switch of the kind its option takes, by the rule config.json is read by
    (redq_cli/checks.py): `seed = true` or `steps = 300.5` is refused here, where the option parser
    would take them as 1 and 300. Text and lists (a sweep's axis, n-critics = [2, 3]) go to the
    option's own parser, as typed on the command line."""
    hint = FIELD_TYPES.get(name, bool if name in SWITCHES else None)
    if (
        isinstance(value, (str, list))
        or hint not in (int, float, bool)
        or (name in FIELD_TYPES and OPTION_SPECS[name].takes_text)
    ):
        return value
    return need_type(value, hint, f"{path}: {key!r} (--{key})", ConfigError)


def read_small_file(path: Path) -> bytes:
    """The bytes of a regular file of at most MAX_OPTIONS_BYTES; a FIFO or a device (/dev/zero) is
    refused before it is read, since reading it would block or never end."""
    try:
        fh = open_regular(path, "rb")
    except NotRegularFile:
        if _is_pipe(path):  # `--config <(printf ...)`: a shell's process substitution is a pipe
            return read_pipe(path)
        raise ConfigError(f"config file {path} is not a regular file") from None
    with fh:
        data = fh.read(MAX_OPTIONS_BYTES + 1)
    if len(data) > MAX_OPTIONS_BYTES:
        raise ConfigError(
            f"config file {path} is larger than {MAX_OPTIONS_BYTES} bytes; an options file is a "
            "few lines"
        )
    return data


def _is_pipe(path: Path) -> bool:
    try:
        return stat.S_ISFIFO(os.stat(path).st_mode)
    except OSError:
        return False


def read_pipe(path: Path, wait_s: float = PIPE_WAIT_S) -> bytes:
    """What a pipe or FIFO gives until its writer closes it, at most MAX_OPTIONS_BYTES within
    `wait_s` seconds: a process substitution is read as a file would be; a FIFO with no writer,
    one that says nothing, or one that never ends is refused in one line, never waited on."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    chunks, size, deadline = [], 0, time.monotonic() + wait_s
    try:
        while size <= MAX_OPTIONS_BYTES:
            try:  # read first: a FIFO with no writer reads as its end at once (select would wait)
                chunk = os.read(fd, 65536)
            except BlockingIOError:  # a writer that has not written yet
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([fd], [], [], left)[0]:
                    raise ConfigError(
                        f"config file {path} is a pipe that did not end within {wait_s:g} s"
                    )
                continue
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    finally:
        os.close(fd)
    if size > MAX_OPTIONS_BYTES:
        raise ConfigError(
            f"config file {path} is larger than {MAX_OPTIONS_BYTES} bytes; "
            "an options file is a few lines"
        )
    if not size:
        raise ConfigError(
            f"config file {path} is a pipe that gave nothing (a FIFO no program writes to?)"
        )
    return b"".join(chunks)


def _flag_value(path: Path, key: str, value: Any) -> Any:
    """TOML value -> what the flag takes: `hidden = [256, 256]` becomes '256,256'; tables are
    refused."""
    if isinstance(value, dict):
        raise ConfigError(f"{path}: {key!r} must be a single value, not a table")
    if key in JOINED_KEYS and isinstance(value, list):
        return ",".join(str(width) for width in value)
    return value


def dump_train_options(cfg: RunConfig, env_kwarg: list[str]) -> str:
    """A TOML file of the resolved `redq train` options that `--config` reads back to the same
    config."""
    options: dict[str, Any] = {"env": cfg.env}
    for name in PRINTED_FIELDS:
        spec = OPTION_SPECS[name]
        if not spec.applies_to(cfg.algo):  # refused for this algorithm, so not printed for it
            continue
        value = getattr(cfg, name)
        if value is None and spec.none_means:
            value = spec.none_means
        elif isinstance(value, tuple):
            value = list(value)
        options[name.replace("_", "-")] = value
    options["env-kwarg"] = list(env_kwarg)  # as typed: the alias's own kwargs are implied by `env`
    header = (
        "# redq train options under their long flag names; use with: redq train --config FILE\n"
    )
    return header + tomli_w.dumps(options)
