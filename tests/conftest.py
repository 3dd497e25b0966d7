"""Shared helpers: run the real `redq` entry point in this process, share one small real run, read
run folders.

Two tiers (docs/testing.md): `pytest -m "not slow"` is the fast tier, `pytest`
runs everything. CLI tests call `redq(...)`, which runs `redq_cli.cli.main`
in this process and puts back what a command may change process-wide. Only
tests about processes start one (signals and kill -9 in test_resume.py, a
lock held by another process, the Ray cluster in test_sweep.py, a fresh
interpreter's imports in test_hardening.py and test_names.py).
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

# the tests import these from here
from testkit.cli_runner import TINY, Ran, copy_run, redq  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]


def read_rows(path: Path, drop=("time_s",)) -> list[dict[str, str]]:
    """CSV rows without wall-clock columns (for exactness comparisons)."""
    with open(path, newline="") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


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
    for part in (
        "policy",
        "critic_ensemble",
        "target_ensemble",
    ):  # with batch-renorm statistics and counters
        for key in a.get(part, {}):
            assert torch.equal(a[part][key], b[part][key]), f"{part}.{key} differs"
    assert torch.equal(a["log_alpha"], b["log_alpha"])
    assert torch.equal(
        a.get("critic_steps", torch.zeros(())), b.get("critic_steps", torch.zeros(()))
    )
    sa, sb = a["critic_optimizer"]["state"], b["critic_optimizer"]["state"]
    assert all(torch.equal(sa[k]["exp_avg_sq"], sb[k]["exp_avg_sq"]) for k in sa)


def assert_same_run(one_go: Path, resumed: Path) -> None:
    """Same CSV rows (wall-clock columns aside), weights and optimiser state: a resume that really
    continues."""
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
    """One small real run (testkit/hostile.py's RUN_ARGS: 300 SAC steps on Pendulum), trained once
    per session. Tests only read it or change copies of it
    (`copy_run`, testkit/hostile.py's `lab`)."""
    from testkit.hostile import make_small_run, snapshot

    run = make_small_run(tmp_path_factory.mktemp("small_run"))
    before = snapshot(run)
    yield run
    assert snapshot(run) == before, (
        "a test changed the shared small_run; change a copy_run of it instead"
    )
