"""Shared helpers: run the real `redq` entry point and read run folders."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Small, fast settings shared by CLI tests: Pendulum-v1 (200-step episodes), tiny networks.
TINY = ["--start-steps", "256", "--batch-size", "64", "--hidden", "32,32", "--threads", "1", "--quiet"]


def run_redq(*args: str, cwd: Path | None = None, timeout: float = 300, check: bool = False,
             env: dict | None = None) -> subprocess.CompletedProcess:
    """Run `python -m redq_cli ARGS` as a user would; returns the completed process."""
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    proc = subprocess.run([sys.executable, "-m", "redq_cli", *map(str, args)], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=timeout, env=full_env)
    if check and proc.returncode != 0:
        raise AssertionError(f"redq {' '.join(map(str, args))} exited {proc.returncode}\n"
                             f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    return proc


def read_rows(path: Path, drop=("time_s",)) -> list[dict[str, str]]:
    """CSV rows without wall-clock columns (for exactness comparisons)."""
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


def only_run(runs_dir: Path) -> Path:
    runs = [p for p in Path(runs_dir).iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    """Tests share two cores with each other; keep torch in-process to one thread."""
    import torch

    torch.set_num_threads(1)


def redq_in_process(capsys, *args) -> tuple[int, str, str]:
    """`redq ARGS` through the real entry point in this process (no torch import per call): (code, out, err)."""
    from redq_cli.cli import main

    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    """One small real run shared by the hardening tests, which damage copies of it (tests/hostile.py)."""
    from hostile import make_small_run

    return make_small_run(tmp_path_factory.mktemp("small_run"))
