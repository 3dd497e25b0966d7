"""Checkpoints and `redq resume`: exact continuation, faults, rotation, locks."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ROOT, TINY, assert_same_run, copy_run, read_rows, redq

from redq_cli.algo.buffer import ReplayBuffer
from redq_cli.runs.store import CheckpointStore, CheckpointWriteError

ALGOS = {
    "sac": ["--algo", "sac", "--alpha", "auto"],
    "redq": ["--algo", "redq", "-N", "3", "-M", "2", "-G", "2", "--alpha", "auto"],
    # warm-up 200: the critics' batch renorm leaves it at step 455 and the policy's at step 855
    # (of 1000)
    "crossq": [
        "--algo",
        "crossq",
        "--alpha",
        "auto",
        "--critic-hidden",
        "48,48",
        "--renorm-warmup",
        "200",
    ],
}


def train_args(env: str, algo: str, steps: int, runs_dir: Path, *extra: str) -> list[str]:
    return [
        "train",
        env,
        *ALGOS[algo],
        "--steps",
        str(steps),
        "--eval-every",
        "300",
        "--eval-episodes",
        "1",
        "--save-every",
        "250",
        "--seed",
        "1",
        "--name",
        "run",
        "--runs-dir",
        str(runs_dir),
        *TINY,
        *extra,
    ]


class OneGoRuns(dict):
    """Reference runs trained to 2T = 1000 steps without stopping (Pendulum), each trained when
    first asked for."""

    def __init__(self, base: Path) -> None:
        super().__init__()
        self.base = base

    def __missing__(self, algo: str) -> Path:
        redq(*train_args("Pendulum-v1", algo, 1000, self.base / algo), check=True)
        self[algo] = self.base / algo / "run"
        return self[algo]


@pytest.fixture(scope="module")
def one_go_runs(tmp_path_factory):
    return OneGoRuns(tmp_path_factory.mktemp("one_go"))


@pytest.mark.slow  # 1000 training steps per run, twice
@pytest.mark.parametrize("algo", list(ALGOS))
@pytest.mark.parametrize("stop_at", [400, 500], ids=["episode-boundary", "mid-episode"])
def test_stop_and_resume_equals_training_in_one_go(tmp_path, one_go_runs, algo, stop_at):
    redq(*train_args("Pendulum-v1", algo, stop_at, tmp_path), check=True)
    proc = redq("resume", tmp_path / "run", "--steps", "1000", "--quiet", check=True)
    assert "warning" not in proc.stdout + proc.stderr
    assert_same_run(one_go_runs[algo], tmp_path / "run")
    status = json.loads((tmp_path / "run" / "status.json").read_text())
    assert [s["start_step"] for s in status["sessions"]] == [0, stop_at]
    # each session records where it ran, so `redq plot` can say which hours compare
    # (TINY: one thread)
    assert [(s["machine"]["host"], s["machine"]["threads"]) for s in status["sessions"]] == [
        (socket.gethostname(), 1)
    ] * 2
    assert (
        status["state"] == "finished" and status["step"] == 1000 and status["stopped_time_s"] >= 0
    )


@pytest.mark.slow
def test_crossq_resume_crosses_the_renorm_warm_up(tmp_path, one_go_runs):
    status = json.loads((one_go_runs["crossq"] / "status.json").read_text())["agent"][
        "batch_renorm"
    ]
    assert status["critics"]["calls"] == status["policy"]["calls"] * 3 + 1 == 745
    assert status["critics"]["phase"] == status["policy"]["phase"] == "renorm"


def _write_old_format(config: dict) -> dict:
    """A config as redq-cli wrote it before CrossQ: one `hidden` list, none of the CrossQ fields."""
    old = {
        k: v
        for k, v in config.items()
        if k
        not in (
            "policy_hidden",
            "critic_hidden",
            "adam_betas",
            "policy_delay",
            "batch_renorm",
            "renorm_warmup",
        )
    }
    old["hidden"] = config["critic_hidden"]
    return old


@pytest.mark.slow
def test_run_folder_of_the_previous_format_resumes_exactly(tmp_path, one_go_runs):
    redq(*train_args("Pendulum-v1", "sac", 500, tmp_path), check=True)
    run = tmp_path / "run"
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps(_write_old_format(config)))
    for ckpt in (run / "checkpoints").glob("step-*"):
        meta = json.loads((ckpt / "meta.json").read_text())
        meta["config"] = _write_old_format(meta["config"])
        meta.pop("agent", None)
        (ckpt / "meta.json").write_text(json.dumps(meta))
    proc = redq("resume", run, "--steps", "1000", "--quiet", check=True)
    assert "warning" not in proc.stdout + proc.stderr
    assert_same_run(one_go_runs["sac"], run)
    proc = redq("eval", run, "--episodes", "1", "--json", check=True)
    assert json.loads(proc.stdout)["experiment_id"] == "SAC_alphaauto"


def test_resume_from_an_earlier_checkpoint_equals_training_in_one_go(small_run, tmp_path):
    """The fast tier's exactness check: the shared 300-step run, rolled back to its step-100
    checkpoint (mid-episode, before updates start at 256), resumes to the same CSVs, weights and
    optimiser state."""
    run = copy_run(small_run, tmp_path)
    for later in ("step-0000000150", "step-0000000200", "step-0000000300"):
        shutil.rmtree(run / "checkpoints" / later)
    for pointer in ("latest", "best"):
        (run / "checkpoints" / pointer).write_text("step-0000000100")
    proc = redq("resume", run, "--quiet", check=True)
    assert "warning" not in proc.stdout + proc.stderr
    assert_same_run(small_run, run)
    status = json.loads((run / "status.json").read_text())
    assert [s["start_step"] for s in status["sessions"]] == [0, 100] and status["step"] == 300


@pytest.mark.slow  # 1400 LunarLander steps
def test_box2d_mid_episode_replay_is_exact(tmp_path):
    """LunarLander cannot be pickled: the partial episode is replayed from its seed, bit for bit."""

    def args(steps, d):
        return [
            "train",
            "lunar",
            "--algo",
            "sac",
            "--steps",
            str(steps),
            "--eval-every",
            "0",
            "--save-every",
            "0",
            "--name",
            "run",
            "--runs-dir",
            str(d),
            *TINY,
        ]

    redq(*args(700, tmp_path / "a"), check=True)
    redq(*args(333, tmp_path / "b"), check=True)
    proc = redq("resume", tmp_path / "b" / "run", "--steps", "700", check=True)
    assert "did not reproduce" not in proc.stdout
    assert_same_run(tmp_path / "a" / "run", tmp_path / "b" / "run")


def _start_background(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "redq_cli", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _wait_for(predicate, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError("timed out waiting")


@pytest.mark.slow  # 1000 training steps in a fresh process, twice
@pytest.mark.parametrize(
    "sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=["term", "int", "kill"]
)
def test_signal_then_resume_is_still_exact(tmp_path, one_go_runs, sig):
    proc = _start_background(train_args("Pendulum-v1", "sac", 1000, tmp_path))
    latest = tmp_path / "run" / "checkpoints" / "latest"
    _wait_for(lambda: latest.exists())  # first checkpoint (step 250) is on disk
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    if sig == signal.SIGKILL:
        assert proc.returncode == -9
    else:
        assert proc.returncode == 130, err
        assert f"redq resume {tmp_path / 'run'}" in out
        status = json.loads((tmp_path / "run" / "status.json").read_text())
        assert status["state"] == "interrupted"
    redq("resume", tmp_path / "run", "--quiet", check=True)
    assert_same_run(one_go_runs["sac"], tmp_path / "run")


@pytest.mark.slow  # 1000 training steps, twice
def test_garbled_latest_checkpoint_falls_back_to_previous(tmp_path, one_go_runs):
    redq(*train_args("Pendulum-v1", "sac", 600, tmp_path), check=True)
    run = tmp_path / "run"
    latest = CheckpointStore(run).resolve("latest")
    state = latest / "state.pt"
    state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])  # a write cut off half-way
    proc = redq("resume", run, "--steps", "1000", check=True)
    assert (
        "state.pt" in proc.stdout
        and "falling back" not in proc.stdout
        and "fell back" in proc.stdout
    )
    assert any(
        p.name.startswith("corrupt-step-0000000600") for p in (run / "checkpoints").iterdir()
    )
    assert_same_run(one_go_runs["sac"], run)  # the earlier checkpoint still continues exactly


def test_disk_full_during_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    store = CheckpointStore(tmp_path)
    buf = ReplayBuffer(100, 3, 1)
    for i in range(10):
        buf.add(np.full(3, i), [0.5], 1.0, np.full(3, i + 1), False)
    tensors = {"w": torch.arange(4.0)}
    episode = {"actions": np.zeros((0, 1), np.float32), "obs": np.zeros(3, np.float32)}
    first = store.save(10, {}, tensors, episode, buf)

    import redq_cli.runs.store as store_module

    def no_space(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store_module, "write_bytes_durable", no_space)
    buf.add(np.zeros(3), [0.1], 0.0, np.zeros(3), True)
    with pytest.raises(
        CheckpointWriteError, match="No space left on device.*previous checkpoint is intact"
    ):
        store.save(11, {}, {"w": torch.zeros(4)}, episode, buf)
    monkeypatch.undo()
    assert store.resolve("latest") == first
    assert not list(store.paths.checkpoints.glob(".tmp-*"))
    loaded = store.load(first)
    restored = ReplayBuffer(100, 3, 1)
    store.restore_buffer(loaded, restored)
    assert restored.added == 10 and np.array_equal(restored.data["obs"][:10], buf.data["obs"][:10])


def test_buffer_segments_are_incremental_and_survive_wraparound(tmp_path):
    """Each save writes only the new transitions; a wrapped ring restores exactly."""
    store = CheckpointStore(tmp_path, keep=2)
    buf = ReplayBuffer(50, 2, 1)
    rng = np.random.default_rng(0)
    episode = {"actions": np.zeros((0, 1), np.float32), "obs": np.zeros(2, np.float32)}
    written = []
    for k in range(1, 8):  # 7 saves of 17 transitions: the 50-slot ring wraps twice
        for _ in range(17):
            buf.add(
                rng.normal(size=2),
                rng.normal(size=1),
                rng.normal(),
                rng.normal(size=2),
                rng.random() < 0.1,
            )
        path = store.save(17 * k, {}, {}, episode, buf)
        meta = json.loads((path / "meta.json").read_text())
        new = set(meta["buffer_segments"]) - set(written)
        assert len(new) == 1 and "-%012d-" % (17 * k) in new.pop()  # only the 17 new rows
        written = meta["buffer_segments"]
    restored = ReplayBuffer(50, 2, 1)
    store.restore_buffer(CheckpointStore(tmp_path).load(store.resolve("latest")), restored)
    assert restored.added == buf.added
    for key in buf.data:
        assert np.array_equal(restored.data[key], buf.data[key])
    # rotation: keep=2 checkpoints; segments nobody references are gone
    assert len(store.checkpoints()) == 2
    on_disk = {p.name for p in store.paths.buffer.iterdir()}
    referenced = set()
    for ckpt in store.checkpoints():
        referenced |= set(json.loads((ckpt / "meta.json").read_text())["buffer_segments"])
    assert on_disk == referenced


@pytest.mark.slow  # 900 training steps
def test_rotation_never_removes_best_or_latest(tmp_path):
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "900",
        "--save-every",
        "100",
        "--keep",
        "2",
        "--eval-every",
        "300",
        "--eval-episodes",
        "1",
        "--name",
        "run",
        "--runs-dir",
        tmp_path,
        *TINY,
        check=True,
    )
    store = CheckpointStore(tmp_path / "run")
    names = [p.name for p in store.checkpoints()]
    best, latest = store.resolve("best").name, store.resolve("latest").name
    assert latest == "step-0000000900" and best in names and latest in names
    assert len(names) <= 3  # keep=2 plus best
    evals = read_rows(tmp_path / "run" / "evals.csv")
    best_step = max(evals, key=lambda r: float(r["mean_return"]))["step"]
    assert best == f"step-{int(best_step):010d}"


def test_loading_never_unpickles(small_run, tmp_path):
    """A state.pt carrying an arbitrary object is refused by weights_only loading."""
    store = CheckpointStore(copy_run(small_run, tmp_path))
    path = store.resolve("latest")

    class Evil:
        def __reduce__(self):
            return (os.system, ("touch " + str(tmp_path / "pwned"),))

    buf = io.BytesIO()
    torch.save({"agent": Evil()}, buf)
    (path / "state.pt").write_bytes(buf.getvalue())
    meta = json.loads((path / "meta.json").read_text())
    import hashlib

    meta["sha256"]["state.pt"] = hashlib.sha256(
        buf.getvalue()
    ).hexdigest()  # even with a matching checksum
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(Exception):
        store.load(path)
    assert not (tmp_path / "pwned").exists()


def test_resume_bad_folders_exit_2(small_run, tmp_path):
    (tmp_path / "empty").mkdir()
    proc = redq("resume", tmp_path / "empty")
    assert proc.returncode == 2 and "not a run folder" in proc.stderr
    run = copy_run(small_run, tmp_path)
    for ckpt in (run / "checkpoints").glob("step-*"):
        shutil.rmtree(ckpt)
    proc = redq("resume", run, "--steps", "600")
    assert (
        proc.returncode == 2 and "no checkpoint" in proc.stderr and "Traceback" not in proc.stderr
    )


def test_resume_of_finished_run_says_so_and_extends_with_steps(small_run, tmp_path):
    run = copy_run(small_run, tmp_path)  # 300 steps
    proc = redq("resume", run, check=True)
    assert "already has 300 steps" in proc.stdout
    redq("resume", run, "--steps", "450", "--quiet", check=True)
    assert json.loads((run / "status.json").read_text())["step"] == 450
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["steps"] == 450 and cfg["resume_overrides"][-1]["changed"] == {"steps": 450}


def test_lock_blocks_a_second_trainer_and_stale_lock_is_taken_over(small_run, tmp_path):
    run = copy_run(small_run, tmp_path)
    lock = run / ".lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(120)"]
    )  # another live process
    try:
        lock.write_text(f"{socket.gethostname()} {holder.pid}")
        proc = redq("resume", run, "--steps", "400")
        assert proc.returncode == 2 and f"being trained by process {holder.pid}" in proc.stderr
    finally:
        holder.kill()
        holder.wait()
    lock.write_text(f"{socket.gethostname()} {holder.pid}")  # that process is gone now
    proc = redq("resume", run, "--steps", "400", check=True)
    assert "stale lock" in proc.stdout and not lock.exists()


def test_resume_refuses_algorithm_changes():
    from redq_cli.algo.config import ConfigError, resolve_config
    from redq_cli.algo.field_roles import resume_config

    saved = resolve_config("sac", steps=1000)
    assert resume_config(saved, {"steps": 2000, "device": "cpu"}).steps == 2000
    with pytest.raises(ConfigError, match="cannot change n_critics"):
        resume_config(saved, {"n_critics": 5})
