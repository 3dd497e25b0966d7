"""The errors the command line turns into exit codes, and where warnings go, in a module that
imports nothing heavy.

`redq --help` and every error in the options themselves must not import torch,
so the CLI catches these classes from here, not from the modules that do the work.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Callable

Warn = Callable[[str], None]  # where a function that carries on past a problem says so


def warn_stderr(text: str) -> None:
    """Warnings and notes go to stderr, so `--json` output on stdout stays one document."""
    print(text, file=sys.stderr, flush=True)


def bad_runs_exit(bad: list[str], total: int, what: str, say: Warn = warn_stderr) -> int:
    """The end of a command over many runs that went on past the bad ones (docs/reliability.md):
    one `error:` line naming them all, after the healthy runs' output; the exit code, 1 (a failure
    at run time, ../shared/DESIGN.md) when any run was bad, else 0."""
    if not bad:
        return 0
    say(f"error: {len(bad)} of {total} runs {what} ({', '.join(bad)}): see above")
    return 1


class ConfigError(ValueError):
    """Bad user input: the CLI prints the message on one line and exits with 2."""


class RunError(Exception):
    """A problem with a run folder or checkpoint the user can act on (exit code 2)."""


class CheckpointCorrupt(RunError):
    """A checkpoint is damaged: a file missing, truncated, not matching its checksum, or not a valid
    record."""


class UnsafePath(CheckpointCorrupt):
    """A name read from a run folder's own files would lead outside the folder, or through a
    symlink."""


class NotRegularFile(CheckpointCorrupt):
    """A FIFO, device, socket or folder where a file of ours should be: reading it could block
    forever."""


class NewerFormat(RunError):
    """A checkpoint or run folder written by a newer version of redq-cli: refused as it is, never
    damage."""


class OutputWriteError(RuntimeError):
    """An output (video, strip, result line) could not be written completely: exit 1, and no partial
    file."""


class NotFinite(RuntimeError):
    """A number the tool computed where a result must be finite is NaN or infinite (a policy
    whose weights or actions are NaN): exit 1 with a message, and nothing of it written (JSON has
    no NaN)."""


class CheckpointWriteError(RuntimeError):
    """Saving failed (disk full, permission denied, ...); the previous checkpoint is untouched."""


def first_line(exc: BaseException, limit: int = 160) -> str:
    """The first line of an exception's message (at most `limit` characters), or its type when it
    has none."""
    lines = str(exc).strip().splitlines()
    return lines[0][:limit] if lines else type(exc).__name__


def describe(exc: BaseException) -> str:
    """`Type: first line of the message`, short enough for a one-line error or warning."""
    return f"{type(exc).__name__}: {first_line(exc)}" if str(exc).strip() else type(exc).__name__


@contextmanager
def refuse_if_out_of_memory(what: str):
    """Turn a failed allocation (torch raises RuntimeError, numpy MemoryError) into a one-line
    RunError."""
    try:
        yield
    except (MemoryError, RuntimeError) as exc:
        if not isinstance(exc, MemoryError) and "alloc" not in str(exc).lower():
            raise
        raise RunError(f"{what} do not fit in memory ({first_line(exc, 120)})") from None
