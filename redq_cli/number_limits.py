"""The one table of what a number given on the command line may be, and the check every option gets.

Every integer and decimal option of every command is checked here before the command runs
(cli/app.py `build_command` wraps each command's callback with `numbers_checked`): a decimal
must be a finite number, an integer at most MAX_MAGNITUDE in size, and the options named in
LIMITS lie in their range. A value outside is bad input: one line, exit 2, before anything is
read, allocated or written. Without this, `--points 10**12` asked numpy for 7 TiB (MemoryError)
and `--episodes 10**12` built a list of 10**12 seeds. Nothing here imports torch or numpy.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, Optional

from redq_cli.errors import ConfigError

# Larger than any count, step or size a run can have, and exact as a float and in JSON.
MAX_MAGNITUDE = 2**53
MAX_SEED = 2**31 - 1  # what `train --seed` takes (algo/validation.py); episode seeds come from it

# flag -> (smallest, largest) allowed; None leaves that side to the command's own check.
LIMITS: dict[str, tuple[Optional[float], Optional[float]]] = {
    "--episodes": (None, 100_000),  # eval, render, watch: each episode is played
    "--points": (None, 100_000),  # plot: the common step grid of every curve
    "--smooth": (None, 10_000_000),  # plot: episodes in the trailing mean
    "--seed": (0, MAX_SEED),
    "--max-steps": (None, 10**9),
    "--strip-frames": (None, 10_000),
    "--strip-cols": (None, 10_000),
    "--workers": (None, 4096),
    "--cpus-per-run": (0, 4096),
    "--gpus-per-run": (0, 1024),
    "--warmup": (None, 10**6),
}


def check_number(flag: str, value: Any) -> Any:
    """`value` when it is a finite number in `flag`'s range, else a one-line ConfigError."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{flag} must be a finite number, got {value}")
    low, high = LIMITS.get(flag, (None, None))
    # A huge integer is a memory or time bomb before any check of the command's; a finite decimal is
    # left to the command's own range (`--fps must be in [0.1, 1000]` says more than a size limit).
    if (low is None and high is None) and isinstance(value, int) and abs(value) > MAX_MAGNITUDE:
        raise ConfigError(f"{flag} is too large in size ({_shown(value)}; at most {MAX_MAGNITUDE})")
    too_low, too_high = low is not None and value < low, high is not None and value > high
    if too_low or too_high or (isinstance(value, int) and abs(value) > MAX_MAGNITUDE):
        allowed = (
            f"in {_shown(low)}..{_shown(high)}"
            if low is not None and high is not None
            else f"at least {_shown(low)}"
            if low is not None
            else f"at most {_shown(high)}"
        )
        raise ConfigError(f"{flag} must be {allowed}, got {_shown(value)}")
    return value


def _shown(value: Any) -> str:
    if value is None:
        return ""
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return text if len(text) <= 24 else f"{text[:12]}... ({len(text)} characters)"


def numbers_checked(callback: Callable, flags: dict[str, str]) -> Callable:
    """`callback` (a command's function, called with its parsed options by name) that first checks
    every number it is given (`check_number`, under the flag `flags` names for each parameter)."""

    @functools.wraps(callback)
    def checked(*args: Any, **kwargs: Any) -> Any:
        for name, value in kwargs.items():
            if name not in flags:
                continue
            for one in value if isinstance(value, (list, tuple)) else [value]:
                if isinstance(one, (int, float)):
                    check_number(flags[name], one)
        return callback(*args, **kwargs)

    return checked
