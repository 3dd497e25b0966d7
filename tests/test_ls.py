"""`redq ls` over real and hand-made run folders, and `redq train --tensorboard`."""

from __future__ import annotations

import csv
import json
import shutil
import socket

import pytest
from conftest import TINY, redq


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One real 300-step Pendulum run, trained with TensorBoard scalars on."""
    runs = tmp_path_factory.mktemp("runs")
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "300",
        "--eval-every",
        "300",
        "--eval-episodes",
        "1",
        "--seed",
        "2",
        "--runs-dir",
        runs,
        "--tensorboard",
        *TINY,
        check=True,
    )
    return runs, runs / "SAC_alphaauto-Pendulum-s2"


def test_train_tensorboard_writes_scalars_beside_the_csvs(trained):
    pytest.importorskip("tensorboard", reason="the [tensorboard] extra is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _, run = trained
    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/episode_return", "eval/mean_return"} <= tags
    with open(run / "episodes.csv") as fh:
        rows = list(csv.DictReader(fh))
    logged = [(e.step, e.value) for e in acc.Scalars("train/episode_return")]
    assert logged == [(int(r["step"]), pytest.approx(float(r["return"]), rel=1e-6)) for r in rows]
    assert acc.Scalars("eval/mean_return")[0].step == 300


def test_ls_json_lists_real_and_broken_runs(trained, tmp_path):
    runs, run = trained
    root = tmp_path / "runs"
    shutil.copytree(runs, root)
    # A run whose process died without recording its end: status says running, the lock's pid is
    # gone.
    dead = root / "dead"
    shutil.copytree(run, dead)
    status = json.loads((dead / "status.json").read_text())
    (dead / "status.json").write_text(json.dumps({**status, "state": "running"}))
    (dead / ".lock").write_text(f"{socket.gethostname()} 999999999")
    failed = root / "sweep" / "failed"
    shutil.copytree(run, failed)
    (failed / "status.json").write_text(
        json.dumps({**status, "state": "failed", "error": "RuntimeError: boom"})
    )

    code, out, err = redq("ls", root, "--json")
    assert code == 0, err
    rows = {r["name"]: r for r in json.loads(out)}  # stdout is exactly one JSON document
    assert set(rows) == {"SAC_alphaauto-Pendulum-s2", "dead", "sweep/failed"}
    real = rows["SAC_alphaauto-Pendulum-s2"]
    with open(run / "episodes.csv") as fh:
        returns = [float(r["return"]) for r in csv.DictReader(fh)]
    assert (real["env"], real["experiment_id"], real["seed"], real["step"], real["steps"]) == (
        "Pendulum",
        "SAC_alphaauto",
        2,
        300,
        300,
    )
    assert real["status"] == "finished" and real["last100"] == round(sum(returns) / len(returns), 2)
    assert real["best_eval"] is not None and real["wall_hours"] is not None
    assert rows["dead"]["status"] == "interrupted"
    assert (
        rows["sweep/failed"]["status"] == "failed"
        and rows["sweep/failed"]["error"] == "RuntimeError: boom"
    )

    code, table, _ = redq("ls", root)
    assert code == 0 and "sweep/failed" in table and "interrupted" in table and "300/300" in table


def test_ls_empty_and_missing_folders(tmp_path):
    code, out, _ = redq("ls", tmp_path, "--json")
    assert code == 0 and json.loads(out) == []
    code, _, err = redq("ls", tmp_path / "nope")
    assert code == 2 and "does not exist" in err and "Traceback" not in err
