"""Shared helpers: run the real `redq` entry point in this process, share one small real run, read run folders.

Two tiers (docs/testing.md): `pytest -m "not slow"` is the fast tier, `pytest`
runs everything. CLI tests call `redq(...)`, which runs `redq_cli.cli.main`
in this process and puts back what a command may change process-wide. Only
tests about processes start one (signals and kill -9 in test_resume.py, a
lock held by another process, the Ray cluster in test_sweep.py, a fresh
interpreter's imports in test_hardening.py and test_names.py).
"""

from __future__ import annotations

import contextlib
import csv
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
import pytest

ROOT = Path(__file__).resolve().parents[1]

# Small, fast settings shared by CLI tests: Pendulum-v1 (200-step episodes), tiny networks.
TINY = ["--start-steps", "256", "--batch-size", "64", "--hidden", "32,32", "--threads", "1", "--quiet"]

# The signals a training session takes over while it trains (train/session.py).
_HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Ran(NamedTuple):
    """What one `redq` command did (named like subprocess.CompletedProcess; unpacks as code, out, err)."""

    returncode: int
    stdout: str
    stderr: str


@contextlib.contextmanager
def _process_state_kept(argv: list[str], env: dict | None):
    """Run a command as if it had the process to itself, then put back what it may change process-wide:
    sys.argv (config.json records it), the environment, the working directory, signal handlers, torch's
    thread count, the global random streams (python, numpy, torch) and warning filters."""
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
    with _process_state_kept(["redq", *argv], env), contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # as the console script would end
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    ran = Ran(code, out.getvalue(), err.getvalue())
    if check and code != 0:
        raise AssertionError(f"redq {' '.join(argv)} exited {code}\nstdout:\n{ran.stdout}\nstderr:\n{ran.stderr}")
    return ran


def read_rows(path: Path, drop=("time_s",)) -> list[dict[str, str]]:
    """CSV rows without wall-clock columns (for exactness comparisons)."""
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


def copy_run(template: Path, where: Path) -> Path:
    """A copy of a run folder (links kept as links) at `where`/runs/<its name>, for a test to change."""
    run = Path(where) / "runs" / Path(template).name
    shutil.copytree(template, run, symlinks=True)
    return run


def only_run(runs_dir: Path) -> Path:
    runs = [p for p in Path(runs_dir).iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]


def final_tensors(run: Path) -> dict:
    """The agent state of a run's latest checkpoint."""
    from redq_cli.runs.store import CheckpointStore

    store = CheckpointStore(run)
    path = store.resolve("latest")
    return store.load(path, with_buffer=False).tensors["agent"]


def assert_same_weights(a: dict, b: dict) -> None:
    import torch

    assert a.keys() == b.keys()
    for part in ("policy", "critic_ensemble", "target_ensemble"):  # with batch-renorm statistics and counters
        for key in a.get(part, {}):
            assert torch.equal(a[part][key], b[part][key]), f"{part}.{key} differs"
    assert torch.equal(a["log_alpha"], b["log_alpha"])
    assert torch.equal(a.get("critic_steps", torch.zeros(())), b.get("critic_steps", torch.zeros(())))
    sa, sb = a["critic_optimizer"]["state"], b["critic_optimizer"]["state"]
    assert all(torch.equal(sa[k]["exp_avg_sq"], sb[k]["exp_avg_sq"]) for k in sa)


def assert_same_run(one_go: Path, resumed: Path) -> None:
    """Same CSV rows (wall-clock columns aside), weights and optimiser state: a resume that really continues."""
    assert read_rows(one_go / "episodes.csv") == read_rows(resumed / "episodes.csv")
    assert read_rows(one_go / "evals.csv") == read_rows(resumed / "evals.csv")
    assert_same_weights(final_tensors(one_go), final_tensors(resumed))


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    """Tests share two cores with each other; keep torch in-process to one thread."""
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    """One small real run (tests/hostile.py's RUN_ARGS: 300 SAC steps on Pendulum), trained once per session. Tests only read it or change copies of it (`copy_run`, tests/hostile.py's `lab`)."""
    from hostile import make_small_run, snapshot

    run = make_small_run(tmp_path_factory.mktemp("small_run"))
    before = snapshot(run)
    yield run
    assert snapshot(run) == before, "a test changed the shared small_run; change a copy_run of it instead"
