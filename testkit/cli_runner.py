"""`redq ARGS` run through the CLI's real entry point in this process, with what a command may
change process-wide put back; the tests' (through conftest.py) and bench/attacks.py's way to run a
command."""

from __future__ import annotations

import contextlib
import io
import os
import random
import shutil
import signal
import sys
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

# Small, fast settings shared by CLI tests: Pendulum-v1 (200-step episodes), tiny networks.
TINY = [
    "--start-steps",
    "256",
    "--batch-size",
    "64",
    "--hidden",
    "32,32",
    "--threads",
    "1",
    "--quiet",
]

# The signals a training session takes over while it trains (train/session.py).
_HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Ran(NamedTuple):
    """What one `redq` command did (named like subprocess.CompletedProcess; unpacks as code, out,
    err)."""

    returncode: int
    stdout: str
    stderr: str


@contextlib.contextmanager
def _process_state_kept(argv: list[str], env: dict | None):
    """Run a command as if it had the process to itself, then put back what it may change
    process-wide: sys.argv (config.json records it), the environment, the working directory, signal
    handlers, torch's thread count, the global random streams (python, numpy, torch) and warning
    filters."""
    import torch

    saved_argv, saved_env, saved_cwd = sys.argv, dict(os.environ), os.getcwd()
    saved_handlers = {s: signal.getsignal(s) for s in _HANDLED_SIGNALS}
    saved_threads = torch.get_num_threads()
    saved_rngs = random.getstate(), np.random.get_state(), torch.get_rng_state()
    sys.argv = argv
    for name, value in (env or {}).items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    try:
        with warnings.catch_warnings():
            yield
    finally:
        sys.argv = saved_argv
        os.environ.clear()
        os.environ.update(saved_env)
        os.chdir(saved_cwd)
        for s, handler in saved_handlers.items():
            signal.signal(s, handler)
        torch.set_num_threads(saved_threads)
        random.setstate(saved_rngs[0])
        np.random.set_state(saved_rngs[1])
        torch.set_rng_state(saved_rngs[2])


def redq(*args, check: bool = False, env: dict | None = None) -> Ran:
    """`redq ARGS` through the CLI's real entry point in this process: (exit code, stdout, stderr).

    `env` sets (a value) or unsets (None) environment variables for the command's duration; `check`
    raises with both streams on a non-zero exit. In this process, a command saves the interpreter's
    and torch's start-up (about 2 s) that `python -m redq_cli` pays each time."""
    from redq_cli.cli import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with (
        _process_state_kept(["redq", *argv], env),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
    ):
        try:
            code = main(argv)
        except SystemExit as exc:  # as the console script would end
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    ran = Ran(code, out.getvalue(), err.getvalue())
    if check and code != 0:
        raise AssertionError(
            f"redq {' '.join(argv)} exited {code}\nstdout:\n{ran.stdout}\nstderr:\n{ran.stderr}"
        )
    return ran


def copy_run(template: Path, where: Path) -> Path:
    """A copy of a run folder (links kept as links) at `where`/runs/<its name>, for a test to
    change."""
    run = Path(where) / "runs" / Path(template).name
    shutil.copytree(template, run, symlinks=True)
    return run
