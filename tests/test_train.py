"""`redq train` end to end through the real entry point."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT, TINY, only_run, read_rows, redq


def test_train_writes_the_run_folder_contract(tmp_path):
    proc = redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "redq",
        "-N",
        "3",
        "-G",
        "2",
        "--alpha",
        "0.2",
        "--steps",
        "500",
        "--eval-every",
        "250",
        "--eval-episodes",
        "2",
        "--save-every",
        "200",
        "--seed",
        "3",
        "--runs-dir",
        tmp_path,
        *TINY,
        check=True,
    )
    run = tmp_path / "REDQ_alpha0.2_N3_G2_M2-Pendulum-s3"
    assert run.is_dir()
    assert f"run folder: {run}" in proc.stdout
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["experiment_id"] == "REDQ_alpha0.2_N3_G2_M2" and cfg["env_id"] == "Pendulum-v1"
    assert (cfg["n_critics"], cfg["m_subset"], cfg["utd"], cfg["alpha"], cfg["seed"]) == (
        3,
        2,
        2,
        0.2,
        3,
    )
    assert "torch" in cfg["versions"] and "train" in cfg["command"]
    episodes = read_rows(run / "episodes.csv", drop=())
    assert [r["step"] for r in episodes] == ["200", "400"] and list(episodes[0]) == [
        "step",
        "episode",
        "return",
        "length",
        "time_s",
    ]
    evals = read_rows(run / "evals.csv", drop=())
    assert [r["step"] for r in evals] == ["250", "500"] and all(r["episodes"] == "2" for r in evals)
    ckpts = sorted(p.name for p in (run / "checkpoints").glob("step-*"))
    assert ckpts[-1] == "step-0000000500"
    assert (run / "checkpoints" / "latest").read_text() == "step-0000000500"
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["step"] == 500


def test_existing_folder_is_never_overwritten(tmp_path):
    args = (
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "300",
        "--eval-every",
        "0",
        "--name",
        "same",
        "--runs-dir",
        tmp_path,
        *TINY,
    )
    redq(*args, check=True)
    first = (tmp_path / "same" / "episodes.csv").read_text()
    proc = redq(*args, check=True)
    assert (tmp_path / "same-1").is_dir() and "same-1" in proc.stdout
    assert (tmp_path / "same" / "episodes.csv").read_text() == first


@pytest.mark.slow  # three runs of 700 steps
def test_same_seed_gives_identical_runs(tmp_path):
    common = (
        "train",
        "Pendulum-v1",
        "--algo",
        "redq",
        "-N",
        "3",
        "-G",
        "2",
        "--steps",
        "700",
        "--eval-every",
        "350",
        "--eval-episodes",
        "1",
        "--seed",
        "5",
        "--runs-dir",
    )
    redq(*common, tmp_path / "a", *TINY, check=True)
    redq(*common, tmp_path / "b", *TINY, check=True)
    a, b = only_run(tmp_path / "a"), only_run(tmp_path / "b")
    assert read_rows(a / "episodes.csv") == read_rows(b / "episodes.csv")
    assert read_rows(a / "evals.csv") == read_rows(b / "evals.csv")
    other = redq(*common[:-3], "--seed", "6", "--runs-dir", tmp_path / "c", *TINY, check=True)
    assert other.returncode == 0
    assert read_rows(only_run(tmp_path / "c") / "episodes.csv") != read_rows(a / "episodes.csv")


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["train", "nosuchenv"], "unknown environment"),
        (["train", "CartPole-v1"], "Box"),
        (["train", "lunar", "-N", "2", "-M", "3"], "cannot exceed -N"),
        (["train", "lunar", "-N", "0"], "-N"),
        (["train", "lunar", "-G", "0"], "-G"),
        (["train", "lunar", "--steps", "0"], "--steps"),
        (["train", "lunar", "--alpha", "-1"], "--alpha"),
        (["train", "lunar", "--batch-size", "9000"], "--batch-size"),
        (["train", "lunar", "--no-such-flag"], "No such option"),
        (["train", "lunar", "--env-kwarg", "nonsense=1"], "cannot create"),
        pytest.param(
            ["train", "lunar", "--device", "cuda"],
            "no CUDA device",
            marks=pytest.mark.skipif(
                __import__("torch").cuda.is_available(), reason="a GPU is present"
            ),
        ),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, args, fragment):
    proc = redq(*args, "--runs-dir", tmp_path / "runs")
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_lunar_alias_is_continuous_lunarlander(tmp_path):
    redq(
        "train",
        "lunar",
        "--algo",
        "sac",
        "--steps",
        "300",
        "--eval-every",
        "0",
        "--runs-dir",
        tmp_path,
        *TINY,
        check=True,
    )
    run = only_run(tmp_path)
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["env_id"] == "LunarLander-v3" and cfg["env_kwargs"] == {"continuous": True}
    assert run.name == "SAC_alphaauto-LunarLander-s0"


def test_help_lists_every_option_with_its_default():
    proc = redq("train", "--help", check=True)
    for flag in (
        "--algo",
        "-N",
        "-M",
        "-G",
        "--alpha",
        "--steps",
        "--seed",
        "--start-steps",
        "--batch-size",
        "--hidden",
        "--lr",
        "--gamma",
        "--tau",
        "--buffer-size",
        "--device",
        "--threads",
        "--env-kwarg",
        "--eval-every",
        "--save-every",
        "--quiet",
        "--name",
        "--runs-dir",
    ):
        assert flag in proc.stdout
    assert proc.stdout.count("[default:") >= 25


@pytest.mark.slow
def test_sac_learns_pendulum(tmp_path):
    """The learning check: SAC on Pendulum-v1 goes from about -1400 to above -400 within 5k
    steps."""
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "5000",
        "--start-steps",
        "1000",
        "--hidden",
        "64,64",
        "--lr",
        "1e-3",
        "--eval-every",
        "1000",
        "--eval-episodes",
        "3",
        "--threads",
        "1",
        "--quiet",
        "--runs-dir",
        tmp_path,
        check=True,
    )
    evals = read_rows(only_run(tmp_path) / "evals.csv")
    returns = np.array([float(r["mean_return"]) for r in evals])
    assert returns[0] < -900  # the untrained policy is bad ...
    assert returns[-1] > -400  # ... and the trained one swings the pendulum up


def test_every_run_and_session_records_the_commit_it_was_trained_from(tmp_path):
    """A study run from a pinned checkout must say which code trained it
    (config.json and each session)."""
    import shutil
    import subprocess

    if (
        shutil.which("git") is None
        or subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True
        ).returncode
        != 0
    ):
        pytest.skip("not a git checkout: there is no commit to record")
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "50",
        "--eval-every",
        "0",
        "--name",
        "run",
        "--runs-dir",
        tmp_path,
        *TINY,
        check=True,
    )
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    status = json.loads((tmp_path / "run" / "status.json").read_text())
    assert config["versions"]["redq-cli commit"].split("-")[0] == head
    assert status["sessions"][0]["commit"] == config["versions"]["redq-cli commit"]
