"""A run folder is a sandbox: named regression tests for each hardening mechanism
(docs/reliability.md).

Every test damages a copy of one small real run and checks the promise: exit 0
with the documented fallback or exit 2 with one line, no traceback, and an
`outside/` folder beside the run (holding a foreign checkpoint and a foreign
buffer segment with valid names) byte-identical afterwards.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import socket

import pytest
from conftest import read_rows, redq
from helpers import TORCH_FREE, one_line_error

from testkit.hostile import edit_json, lab, latest_checkpoint, snapshot

EVAL = ["--episodes", "1", "--max-steps", "5", "--json"]


@pytest.fixture
def template(small_run):
    return small_run


@pytest.fixture
def room(template, tmp_path):
    run, outside = lab(template, tmp_path)
    return run, outside, snapshot(outside)


# -------------------------------------------------------------------- pointers and segment names


@pytest.mark.parametrize(
    "target", ["../../../outside/ckpt/step-0000000100", "ABSOLUTE", "step-0000000100/../../.."]
)
def test_a_pointer_that_leaves_the_run_is_not_followed(room, target):
    run, outside, before = room
    if target == "ABSOLUTE":
        target = str(outside / "ckpt" / "step-0000000100")
    (run / "checkpoints" / "latest").write_text(target)
    code, out, err = redq("eval", run, *EVAL)
    assert code == 0, err
    assert (
        json.loads(out)["checkpoint"] == "step-0000000300"
    )  # the newest complete checkpoint of the run itself
    assert "ignoring the `latest` pointer" in err
    assert snapshot(outside) == before


def test_a_pointer_that_is_a_symlink_is_not_followed(room):
    run, outside, before = room
    pointer = run / "checkpoints" / "best"
    pointer.unlink()
    pointer.symlink_to(outside / "notes.txt")
    code, out, err = redq("eval", run, "--checkpoint", "best", *EVAL)
    assert code == 0, err
    assert json.loads(out)["checkpoint"] == "step-0000000300" and "symbolic link" in err
    assert snapshot(outside) == before


def test_segment_names_from_meta_cannot_leave_the_run(room, template):
    """A foreign .npz named in meta.json is never loaded: the checkpoint is damaged and resume falls
    back."""
    run, outside, before = room
    meta_file = latest_checkpoint(run) / "meta.json"
    meta = json.loads(meta_file.read_text())
    foreign = next(p.name for p in outside.iterdir() if p.suffix == ".npz")
    meta["buffer_segments"] = [f"../../../../outside/{foreign}"]
    meta_file.write_text(json.dumps(meta))
    code, out, err = redq("resume", run, "--quiet")
    assert code == 0, err
    assert (
        "not a segment name of the store" in out and "fell back to the previous checkpoint" in out
    )
    assert read_rows(run / "episodes.csv") == read_rows(
        template / "episodes.csv"
    )  # resumed exactly from 200
    assert snapshot(outside) == before


def test_a_symlinked_buffer_folder_is_refused_and_nothing_is_written(room):
    run, outside, before = room
    buffer = run / "checkpoints" / "buffer"
    for seg in buffer.iterdir():
        (outside / seg.name).write_bytes(seg.read_bytes())
        seg.unlink()
    buffer.rmdir()
    buffer.symlink_to(outside)
    before = snapshot(outside)
    run_before = snapshot(run)
    code, _, err = redq("resume", run, "--steps", "400", "--quiet")
    one_line_error(code, err)
    assert "symbolic link" in err
    assert snapshot(outside) == before and snapshot(run) == run_before


def test_rotation_deletes_only_the_stores_own_names(room):
    run, outside, before = room
    keepsake = run / "checkpoints" / "my-notes.txt"
    keepsake.write_text("mine")
    (run / "checkpoints" / "buffer" / "mine.npz").write_bytes(b"user data")
    code, _, err = redq("resume", run, "--steps", "400", "--keep", "1", "--quiet")
    assert code == 0, err
    assert keepsake.read_text() == "mine" and (run / "checkpoints" / "buffer" / "mine.npz").exists()
    assert snapshot(outside) == before


# -------------------------------------------------------------------- damaged records fall back


def pickled_state(checkpoint):
    """state.pt replaced by a pickle that would run code, with meta.json's checksum updated to
    match."""

    class Boom:
        def __reduce__(self):
            return (os.system, ("touch /tmp/redq-pwned",))

    data = pickle.dumps({"agent": Boom()})
    (checkpoint / "state.pt").write_bytes(data)
    edit_json(
        checkpoint / "meta.json",
        sha256={
            **json.loads((checkpoint / "meta.json").read_text())["sha256"],
            "state.pt": hashlib.sha256(data).hexdigest(),
        },
    )


DAMAGE = {
    "empty meta": lambda ckpt: (ckpt / "meta.json").write_text("{}"),
    "meta step a string": lambda ckpt: edit_json(ckpt / "meta.json", step="300"),
    "meta negative step": lambda ckpt: edit_json(ckpt / "meta.json", step=-5),
    "episode beyond step": lambda ckpt: edit_json(ckpt / "meta.json", episode=10**6),
    "meta not json": lambda ckpt: (ckpt / "meta.json").write_bytes(b"\xff\x00{"),
    "pickle with matching checksum": pickled_state,
}


@pytest.mark.parametrize("damage", DAMAGE)
def test_resume_sets_a_damaged_checkpoint_aside_and_falls_back(room, template, damage):
    run, outside, before = room
    latest = latest_checkpoint(run)
    DAMAGE[damage](latest)
    code, out, err = redq("resume", run, "--quiet")
    assert code == 0, err
    warning = next(line for line in out.splitlines() if line.startswith("warning:"))
    assert "meta.json" in warning or "state.pt" in warning
    assert (
        "moved it to corrupt-step-0000000300" in warning
        and "fell back to the previous checkpoint" in warning
    )
    assert read_rows(run / "episodes.csv") == read_rows(template / "episodes.csv")
    assert not os.path.exists("/tmp/redq-pwned")
    assert snapshot(outside) == before


@pytest.mark.parametrize("damage", ["empty meta", "pickle with matching checksum"])
def test_eval_skips_a_damaged_checkpoint_and_changes_nothing(room, damage):
    run, outside, before = room
    DAMAGE[damage](latest_checkpoint(run))
    run_before = snapshot(run)
    code, out, err = redq("eval", run, *EVAL)
    assert code == 0, err
    assert json.loads(out)["checkpoint"] == "step-0000000200" and "skipped it" in err
    after = snapshot(run)
    assert {
        k: v for k, v in after.items() if k != "eval_results.jsonl"
    } == run_before  # only the result line
    assert snapshot(outside) == before


def test_eval_with_every_checkpoint_damaged_is_one_line(room):
    run, _, _ = room
    for ckpt in (run / "checkpoints").glob("step-*"):
        (ckpt / "meta.json").write_text("[]")
    code, _, err = redq("eval", run, "--episodes", "1")
    assert (
        code == 2
        and err.strip().splitlines()[-1]
        == f"error: no readable checkpoint in {run / 'checkpoints'}"
    )


@pytest.mark.parametrize("command", ["resume", "eval", "render", "ls", "plot"])
def test_a_config_json_with_wrong_types_is_one_line_exit_2(room, command):
    run, _, _ = room
    edit_json(run / "config.json", n_critics="2")
    args = {
        "resume": ["resume", run],
        "eval": ["eval", run, "--episodes", "1"],
        "render": ["render", run],
        "ls": ["ls", run],
        "plot": ["plot", run, "--out", run.parent / "c.png"],
    }[command]
    code, out, err = redq(*args)
    if command == "ls":  # one damaged run is listed with its reason, named, and exit 1 at the end
        assert code == 1 and "damaged" in out and f"damaged run {run}" in err, err
        assert [line for line in err.splitlines() if line.startswith("error:")] == [
            f"error: 1 of 1 runs damaged ({run}): see above"
        ]
    elif command == "plot":
        one_line_error(
            code, "\n".join(line for line in err.splitlines() if not line.startswith("warning:"))
        )
        assert "n_critics must be an integer" in err
    else:
        one_line_error(code, err)
        assert "config.json is damaged: n_critics must be an integer" in err


# -------------------------------------------------------------------- check everything, then write


def test_refused_resume_writes_nothing(room):
    """Another live process holds the lock: resume refuses before rewriting config.json or anything
    else."""
    run, _, _ = room
    (run / ".lock").write_text(f"{socket.gethostname()} {os.getpid()}")
    run_before = snapshot(run)
    code, _, err = redq("resume", run, "--steps", "900", "--eval-every", "50")
    one_line_error(code, err)
    assert "is being trained by process" in err and snapshot(run) == run_before


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--name", "../escaped"], "--name must be a single folder name"),
        (["--name", "ABSOLUTE"], "--name must be a single folder name"),
        (["--seed", "-1"], "--seed must be in"),
        (["--lr", "inf"], "--lr must be a finite number"),
        (["--gamma", "nan"], "--gamma must be a finite number"),
        (["--env-kwarg", "g=bogus"], "fails on its first step"),
        (["--buffer-size", str(10**12)], "more than this machine's"),
    ],
)
def test_train_checks_everything_before_it_creates_a_folder(tmp_path, args, fragment):
    args = [str(tmp_path / "abs") if a == "ABSOLUTE" else a for a in args]
    code, _, err = redq(
        "train", "Pendulum-v1", "--steps", "50", "--runs-dir", tmp_path / "runs", "--quiet", *args
    )
    one_line_error(code, err)
    assert fragment in err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
    assert not (tmp_path / "escaped").exists() and not (tmp_path / "abs").exists()


def test_a_runs_dir_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    code, _, err = redq(
        "train", "Pendulum-v1", "--steps", "50", "--runs-dir", tmp_path / "file" / "runs"
    )
    one_line_error(code, err)
    assert "is a file, not a folder" in err


# -------------------------------------------------------------------- many runs degrade per run


def test_ls_and_plot_name_the_damaged_run_and_keep_the_others(room, template):
    run, _, _ = room
    good = run.parent / "good"
    import shutil

    shutil.copytree(template, good)
    (run / "config.json").write_text('{"seed": "three"')
    code, out, err = redq("ls", run.parent, "--json")
    assert code == 1, err  # the whole list, then exit 1 for the damaged run
    rows = {r["name"]: r for r in json.loads(out)}
    assert rows["good"]["status"] == "finished" and rows["run"]["status"] == "damaged"
    assert "not valid JSON" in rows["run"]["error"]
    assert err.splitlines()[-1] == f"error: 1 of 2 runs damaged ({run}): see above"
    code, out, err = redq("plot", run.parent, "--out", run.parent / "curves.png", "--markdown")
    assert code == 1, err  # the figures and the table of the healthy run, then exit 1
    assert f"skipping damaged run {run}" in err and (run.parent / "curves.png").exists()
    assert "SAC_alphaauto" in out and err.splitlines()[-1].startswith("error: 1 of 2 runs damaged")


def test_sweep_leaves_a_damaged_run_alone_and_plans_the_others(tmp_path, template):
    import shutil

    sweep = tmp_path / "sw"
    common = [
        "--algo",
        "sac",
        "--seeds",
        "3-4",
        "--steps",
        "300",
        "--name",
        "sw",
        "--runs-dir",
        tmp_path,
    ]
    shutil.copytree(template, sweep / "SAC_alphaauto-Pendulum-s3")
    edit_json(sweep / "SAC_alphaauto-Pendulum-s3" / "config.json", critic_hidden="big")
    code, out, err = redq(
        "sweep",
        "--env",
        "Pendulum-v1",
        *common,
        "--start-steps",
        "256",
        "--batch-size",
        "64",
        "--hidden",
        "32,32",
        "--dry-run",
        "--no-estimate",  # the plan, untimed
    )
    assert code == 1, err  # the whole plan, then exit 1 as the sweep itself would
    assert "leaving damaged run" in err and "critic_hidden must be a list of integers" in err
    assert (
        "damaged  SAC_alphaauto-Pendulum-s3" in out and "start    SAC_alphaauto-Pendulum-s4" in out
    )
    assert err.splitlines()[-1] == (
        "error: 1 of 2 runs damaged, left alone (SAC_alphaauto-Pendulum-s3): see above"
    )


# -------------------------------------------------------------------- bounded work


def test_a_huge_seed_range_is_refused_at_once():
    code, _, err = redq("sweep", "--seeds", "0-99999999", "--dry-run")
    one_line_error(code, err)
    assert "100000000 runs" in err and "at most 10000" in err


def test_a_huge_grid_is_refused_at_once():
    many = ",".join(str(n) for n in range(1, 102))
    code, _, err = redq("sweep", "-N", many, "-G", many, "--dry-run")
    one_line_error(code, err)
    assert "gives 10201 runs" in err and "at most 10000" in err


def test_dry_run_validates_workers_like_the_real_run(tmp_path):
    code, _, err = redq(
        "sweep", "--algo", "sac", "--workers", "-1", "--dry-run", "--runs-dir", tmp_path
    )
    one_line_error(code, err)
    assert "--workers and --threads must be >= 0" in err


# -------------------------------------------------------------------- option errors stay torch-free


@pytest.mark.parametrize(
    "args",
    [
        ["train", "Pendulum-v1", "--seed", "-1"],
        ["train", "lunar", "--lr", "inf"],
        ["train", "lunar", "--name", "../x"],
        ["train", "lunar", "-M", "5", "-N", "2"],
        ["sweep", "--seeds", "0-99999999", "--dry-run"],
        ["--help"],
    ],
)
def test_errors_in_the_options_import_no_torch(args):
    import subprocess
    import sys

    from conftest import ROOT

    proc = subprocess.run(
        [sys.executable, "-c", TORCH_FREE, *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["code"] == (0 if args == ["--help"] else 2) and not result["torch"], result
