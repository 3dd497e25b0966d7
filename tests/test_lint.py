"""The tree passes its linter: `ruff check .` and `ruff format --check .` from the repository root,
with pyproject.toml's settings (100 columns; pycodestyle, pyflakes, import order), on the ruff
version the `test` extra pins."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("ruff") is None,
    reason='ruff is not installed (pip install -e ".[test]" installs the pinned version)',
)


def ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args], cwd=ROOT, capture_output=True, text=True
    )


def failure(ran: subprocess.CompletedProcess) -> str:
    version = ruff("--version").stdout.strip()
    return f"ruff {' '.join(ran.args[3:])} ({version}):\n{ran.stdout}{ran.stderr}"


def test_ruff_check_finds_nothing():
    ran = ruff("check", "--output-format", "concise", ".")
    assert ran.returncode == 0, failure(ran)


def test_the_tree_is_as_ruff_format_writes_it():
    ran = ruff("format", "--check", ".")
    assert ran.returncode == 0, failure(ran)
