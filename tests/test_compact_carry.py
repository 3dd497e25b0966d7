"""A carry's replay buffer kept as actions and episode seeds, rebuilt by replay
(sweep/replay_carry.py).

The promises: the seeds recovered from a run's records are the ones its trainer drew; a run carried
this way, restored and resumed equals the run trained in one go (same CPU), a ring buffer that
wrapped included; a segment that does not replay to its stored rows, or a run whose seeds cannot
be recovered, is carried as stored and the save says why; a replay file whose rebuild differs from
its checksums, or that is no replay file, refuses the restore of its record in one line and writes
nothing; carries of the full format, the committed ones included, keep restoring.
"""

from __future__ import annotations

import io
import json
import shutil
import zlib
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, TINY, assert_same_run, redq
from helpers import rolled_back

from redq_cli.algo.buffer import TRANSITION_FIELDS

LUNAR = [
    "train",
    "lunar",
    "--algo",
    "sac",
    "--alpha",
    "0.05",
    "--seed",
    "4",
    "--save-every",
    "250",
    "--eval-every",
    "400",
    "--eval-episodes",
    "1",
    "--name",
    "run",
    *TINY,
]
# A carry of the full format, saved by d4caf92 (the commit before compact carries) from an
# interrupted 32-wide SAC run: `redq train lunar --algo sac --alpha 0.2 --seed 8 --hidden 32,32
# --start-steps 500 --save-every 1000`, Ctrl-C at step 8,193, then `redq records save`.
COMMITTED = ROOT / "tests/fixtures/carry-d4caf92/SAC_alpha0.2-LunarLander-s8"


def interrupted(run: Path) -> Path:
    """`run`, finished at its last checkpoint, made an interrupted run there (what SIGTERM
    leaves)."""
    status = json.loads((run / "status.json").read_text())
    (run / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    return run


def npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def buffer_files(folder: Path) -> list[str]:
    return sorted(p.name for p in (folder / "checkpoints" / "buffer").iterdir())


def save(sweep: Path, kept: Path, *extra):
    return redq("records", "save", sweep, "--to", kept, *extra)


def restore(kept: Path, fresh: Path):
    return redq("records", "restore", kept, "--to", fresh)


@pytest.fixture(scope="module")
def lunar(tmp_path_factory):
    """LunarLander SAC trained to 1000 steps in one go, and to 600 (stopped mid-episode) with the
    seeds its trainer drew recorded."""
    from redq_cli.train.trainer import Trainer

    base = tmp_path_factory.mktemp("lunar")
    redq(*LUNAR, "--steps", "1000", "--runs-dir", base / "one_go", check=True)
    drawn: list[int] = []
    begin = Trainer.begin_episode

    def recording(trainer):
        begin(trainer)
        drawn.append(trainer.episode_seed)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Trainer, "begin_episode", recording)
        redq(*LUNAR, "--steps", "600", "--runs-dir", base / "sweep", check=True)
    return base / "one_go" / "run", interrupted(base / "sweep" / "run"), drawn


@pytest.mark.slow  # trains 1,600 LunarLander steps (the module's fixture)
def test_the_recovered_seeds_are_the_ones_the_trainer_drew(lunar):
    from helpers import run_config

    from redq_cli.runs.store import CheckpointStore
    from redq_cli.sweep.replay_carry import _run_episodes

    _, run, drawn = lunar
    store = CheckpointStore(run)
    meta = store.load(store.resolve("latest"), with_buffer=False).record()
    episodes = _run_episodes(run, run_config(run), meta, act_dim=2)
    assert len(drawn) > 3 and episodes.seeds == drawn  # the last: the unfinished episode's


@pytest.mark.slow  # the LunarLander fixture, then 400 steps more
def test_a_compact_carry_restores_and_resumes_bit_for_bit(lunar, tmp_path):
    one_go, run, _ = lunar
    sweep, kept, fresh = tmp_path / "sweep", tmp_path / "kept", tmp_path / "fresh"
    shutil.copytree(run, sweep / "run", symlinks=True)
    saved = save(sweep, kept)
    assert saved.returncode == 0 and "carried at step 600" in saved.stdout, saved
    assert "note:" not in saved.stdout
    names = buffer_files(kept / "run")
    assert names and all(n.startswith("replay-") for n in names)
    stored = lambda files: sum(len(zlib.compress(p.read_bytes(), 6)) for p in files)  # noqa: E731
    compact = stored((kept / "run/checkpoints/buffer").iterdir())
    # 600 transitions, a third of them random: about 2.5x; 40k of a run's: about 10x (docs)
    assert compact < stored((run / "checkpoints" / "buffer").iterdir()) / 2
    ledger = json.loads((tmp_path / "carry-ledger.json").read_text())
    assert (
        ledger["total_bytes"]
        == json.loads((kept / "run" / "record.json").read_text())["carry"]["bytes"]
    )

    restored = restore(kept, fresh)
    assert restored.returncode == 0 and "rebuilding run's replay buffer" in restored.stdout, (
        restored
    )
    assert buffer_files(fresh / "run") == buffer_files(run)
    for name in buffer_files(run):
        ours, theirs = (
            npz(fresh / "run/checkpoints/buffer" / name),
            npz(run / "checkpoints/buffer" / name),
        )
        assert all(ours[f].tobytes() == theirs[f].tobytes() for f in TRANSITION_FIELDS), name
    redq("resume", fresh / "run", "--steps", "1000", "--quiet", check=True)
    assert_same_run(one_go, fresh / "run")


PENDULUM = [
    "train",
    "Pendulum-v1",
    "--algo",
    "sac",
    "--seed",
    "5",
    "--save-every",
    "100",
    "--buffer-size",
    "150",
    "--eval-every",
    "300",
    "--eval-episodes",
    "1",
    "--name",
    "run",
    *TINY,
    "--start-steps",
    "100",
]  # the last --start-steps given counts: within the buffer of 150


@pytest.mark.slow  # trains 800 Pendulum steps and resumes 200
def test_a_wrapped_ring_buffer_keeps_the_head_it_cannot_replay_and_resumes_bit_for_bit(tmp_path):
    """Buffer 150, carried at 300: the checkpoint keeps transitions 100.. of episode 0 (0..199),
    whose start no segment holds; those rows go as stored, the rest by replay."""
    redq(*PENDULUM, "--steps", "500", "--runs-dir", tmp_path / "one_go", check=True)
    redq(*PENDULUM, "--steps", "300", "--runs-dir", tmp_path / "sweep", check=True)
    kept, fresh = tmp_path / "kept", tmp_path / "fresh"
    interrupted(tmp_path / "sweep" / "run")
    assert save(tmp_path / "sweep", kept).returncode == 0
    first, second = buffer_files(kept / "run")
    assert first.startswith("replay-000000000100-") and second.startswith("replay-000000000200-")
    head = npz(kept / "run/checkpoints/buffer" / first)
    assert len(head["head_rew"]) == 100 and len(head["seeds"]) == 0
    assert len(npz(kept / "run/checkpoints/buffer" / second)["seeds"]) == 1
    assert restore(kept, fresh).returncode == 0
    redq("resume", fresh / "run", "--steps", "500", "--quiet", check=True)
    assert_same_run(tmp_path / "one_go" / "run", fresh / "run")


def test_rows_that_do_not_replay_are_carried_as_stored_and_restored_as_they_were(
    small_run, tmp_path
):
    """A segment whose rows its actions do not replay to (as from another env wrapper) is copied
    as stored, the others by replay; the save names it."""
    run = rolled_back(shutil.copytree(small_run, tmp_path / "sweep" / "run", symlinks=True), 200)
    second = sorted((run / "checkpoints" / "buffer").glob("seg-000000000100-*"))[0]
    rows = npz(second)
    rows["obs"][5, 0] += 1.0
    np.savez(second, **rows)
    saved = save(tmp_path / "sweep", tmp_path / "kept")
    assert (
        saved.returncode == 0 and f"note: run: {second.name} is carried as stored" in saved.stdout
    )
    kinds = {int(n.split("-")[1]): n.split("-")[0] for n in buffer_files(tmp_path / "kept" / "run")}
    assert kinds == {0: "replay", 100: "seg", 150: "replay"}  # small_run saved at 100, 150 and 200
    assert restore(tmp_path / "kept", tmp_path / "fresh").returncode == 0
    meta = json.loads((run / "checkpoints" / "step-0000000200" / "meta.json").read_text())
    assert buffer_files(tmp_path / "fresh" / "run") == meta["buffer_segments"]
    for name in meta["buffer_segments"]:
        ours = npz(tmp_path / "fresh/run/checkpoints/buffer" / name)
        theirs = npz(run / "checkpoints/buffer" / name)
        assert all(np.array_equal(ours[f], theirs[f]) for f in TRANSITION_FIELDS), name


def test_seeds_that_cannot_be_recovered_carry_the_buffer_as_stored(small_run, tmp_path):
    run = rolled_back(shutil.copytree(small_run, tmp_path / "sweep" / "run", symlinks=True), 200)
    lines = (run / "episodes.csv").read_text().splitlines(keepends=True)
    (run / "episodes.csv").write_text(lines[0])  # the episode that ended at step 200 lost
    saved = save(tmp_path / "sweep", tmp_path / "kept")
    assert saved.returncode == 0, saved
    assert (
        "its buffer is carried as stored: episodes.csv holds 0 episodes up to step 200"
        in saved.stdout
    )
    assert all(n.startswith("seg-") for n in buffer_files(tmp_path / "kept" / "run"))


def test_a_full_format_carry_carried_again_keeps_its_segments_and_adds_replay_files(
    small_run, tmp_path
):
    sweep, kept = tmp_path / "sweep", tmp_path / "kept"
    run = rolled_back(shutil.copytree(small_run, sweep / "run", symlinks=True), 200)
    assert save(sweep, kept, "--full-buffer").returncode == 0
    before = {
        n: (kept / "run/checkpoints/buffer" / n).read_bytes() for n in buffer_files(kept / "run")
    }
    assert all(n.startswith("seg-") for n in before)
    redq("resume", run, "--steps", "300", "--quiet", check=True)
    interrupted(run)
    assert save(sweep, kept).returncode == 0
    after = buffer_files(kept / "run")
    assert [n for n in after if n.startswith("seg-")] == sorted(before)
    assert all(
        (kept / "run/checkpoints/buffer" / n).read_bytes() == data for n, data in before.items()
    )
    assert [n[:20] for n in after if n.startswith("replay-")] == ["replay-000000000200-"]
    assert restore(kept, tmp_path / "fresh").returncode == 0
    assert buffer_files(tmp_path / "fresh" / "run") == buffer_files(run)


def rewrite(path: Path, change) -> None:
    arrays = npz(path)
    change(arrays)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())


@pytest.mark.parametrize(
    "change, said",
    [
        (
            lambda a: a["digests"].__setitem__((0, 0), a["digests"][0, 0] ^ 1),
            "differ from their sha256",
        ),
        (lambda a: a["act"].__setitem__((7, 0), -a["act"][7, 0]), "differ from their sha256"),
        (lambda a: a.pop("lengths"), "is not a replay file of transitions 100..149"),
    ],
)
def test_a_replay_that_differs_from_its_checksums_refuses_the_restore(
    small_run, tmp_path, change, said
):
    sweep, kept, fresh = tmp_path / "sweep", tmp_path / "kept", tmp_path / "fresh"
    rolled_back(shutil.copytree(small_run, sweep / "run", symlinks=True), 200)
    assert save(sweep, kept).returncode == 0
    rewrite(sorted((kept / "run/checkpoints/buffer").glob("replay-000000000100-*"))[0], change)
    refused = restore(kept, fresh)
    assert refused.returncode == 1 and "Traceback" not in refused.stdout + refused.stderr
    [line] = [line for line in refused.stdout.splitlines() if line.startswith("refused run:")]
    assert said in line and line.endswith("; not restored")
    assert refused.stderr.count("error:") == 1
    assert not (fresh / "run").exists() and not [
        p for p in fresh.iterdir() if p.name.startswith(".")
    ]


def committed_copy(tmp_path: Path) -> Path:
    """A copy of a committed carry of the full format (the committed records are never written)."""
    records = tmp_path / "records"
    shutil.copytree(COMMITTED, records / COMMITTED.name, symlinks=True)
    return records


def assert_restored_as_committed(run: Path) -> None:
    committed = COMMITTED / "checkpoints" / "buffer"
    assert buffer_files(run) == sorted(p.name for p in committed.iterdir())
    for name in buffer_files(run):
        ours, theirs = npz(run / "checkpoints/buffer" / name), npz(committed / name)
        assert all(ours[f].tobytes() == theirs[f].tobytes() for f in TRANSITION_FIELDS), name


def test_a_committed_carry_of_the_full_format_restores_and_loads(tmp_path):
    from redq_cli.algo.buffer import ReplayBuffer
    from redq_cli.runs.store import CheckpointStore

    restored = restore(committed_copy(tmp_path), tmp_path / "fresh")
    assert restored.returncode == 0 and "rebuilding" not in restored.stdout, restored
    run = tmp_path / "fresh" / COMMITTED.name
    assert_restored_as_committed(run)
    store = CheckpointStore(run)
    loaded = store.load(store.resolve("latest"))
    buffer = ReplayBuffer(loaded.meta["buffer_added"], 8, 2)
    store.restore_buffer(loaded, buffer)
    assert buffer.added == 8193


@pytest.mark.slow  # replays 8,193 LunarLander steps twice (save and restore)
def test_a_committed_carry_carried_again_by_replay_rebuilds_the_same_buffer(tmp_path):
    assert restore(committed_copy(tmp_path), tmp_path / "sweep").returncode == 0
    saved = save(tmp_path / "sweep", tmp_path / "kept")
    assert saved.returncode == 0 and "note:" not in saved.stdout, saved
    assert all(n.startswith("replay-") for n in buffer_files(tmp_path / "kept" / COMMITTED.name))
    assert restore(tmp_path / "kept", tmp_path / "fresh").returncode == 0
    assert_restored_as_committed(tmp_path / "fresh" / COMMITTED.name)
