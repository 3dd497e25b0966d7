"""Write-then-publish, names that cannot collide, and one containment rule for every folder we write
(docs/reliability.md, second pass). Each test fails without its mechanism.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, redq
from helpers import one_line_error

from testkit.hostile import lab, snapshot

EVAL = ["--episodes", "1", "--max-steps", "5"]


@pytest.fixture
def room(small_run, tmp_path):
    run, outside = lab(small_run, tmp_path)
    return run, outside, snapshot(outside)


# ---------------------------------------------------------------- containment: open_inside


def test_open_inside_refuses_fifos_devices_and_links_outside_without_blocking(tmp_path):
    from redq_cli.errors import NotRegularFile, UnsafePath
    from redq_cli.runs.paths import check_regular_file, create_new, open_inside, open_regular

    run = tmp_path / "run"
    run.mkdir()
    (run / "notes.txt").write_bytes(b"mine")
    os.mkfifo(run / "pipe")  # opening it for reading would block until a writer came
    (run / "zero").symlink_to("/dev/zero")
    (run / "away").symlink_to(tmp_path)
    assert open_inside(run, "notes.txt").read() == b"mine"
    with pytest.raises(NotRegularFile):
        open_inside(run, "pipe")
    for path in (run / "pipe", Path("/dev/zero")):
        with pytest.raises(NotRegularFile):
            check_regular_file(path)
        with pytest.raises(NotRegularFile):
            open_regular(path)  # reading /dev/zero would never end
    with pytest.raises(UnsafePath):
        open_inside(run, "zero")
    with pytest.raises(UnsafePath, match="leads outside the run folder"):
        open_inside(run, "away/x.log", "ab")
    assert not (tmp_path / "x.log").exists()
    assert (
        create_new(run / "claimed")
        and not create_new(run / "claimed")
        and not create_new(run / "notes.txt")
    )


@pytest.mark.parametrize("thing", ["file", "fifo", "file as parent"])
def test_a_folder_of_ours_with_something_else_in_its_place_is_refused_in_one_line(tmp_path, thing):
    from redq_cli.errors import NotRegularFile
    from redq_cli.runs.paths import RunPaths

    if thing == "fifo":
        os.mkfifo(tmp_path / "logs")
    else:
        (tmp_path / "logs").write_text("a file of the user's\n")
    parts = ("logs", "run") if thing == "file as parent" else ("logs",)
    with pytest.raises(NotRegularFile, match="is not a folder"):  # not FileExistsError from mkdir
        RunPaths(tmp_path).folder(*parts)
    assert thing == "fifo" or (tmp_path / "logs").read_text() == "a file of the user's\n"


# ---------------------------------------------------------------- eval_results.jsonl


def _append_many(run: str, worker: int) -> None:
    from redq_cli.analysis.evaluation import append_result

    for k in range(60):
        append_result(Path(run), {"worker": worker, "k": k, "pad": "x" * 500})


def test_concurrent_evals_each_keep_their_line(room):
    """Four processes appending at once: every line is there, whole
    (the old read-modify-write lost most)."""
    run, _, _ = room
    (run / "eval_results.jsonl").write_text('{"cut": "off mid-l')  # a writer killed mid-line before
    workers = [
        mp.get_context("fork").Process(target=_append_many, args=(str(run), w)) for w in range(4)
    ]
    for w in workers:
        w.start()
    for w in workers:
        w.join(120)
    lines = (run / "eval_results.jsonl").read_text().splitlines()
    assert lines[0] == '{"cut": "off mid-l' and len(lines) == 1 + 4 * 60
    records = [json.loads(line) for line in lines[1:]]
    assert sorted((r["worker"], r["k"]) for r in records) == [
        (w, k) for w in range(4) for k in range(60)
    ]


def test_eval_shows_the_scores_before_it_fails_to_record_them(room):
    run, _, _ = room
    (run / "eval_results.jsonl").mkdir()  # as unwritable as a read-only run, for root too
    code, out, err = redq("eval", run, *EVAL)
    one_line_error(code, err)
    assert "return mean" in out and "eval_results.jsonl is not a regular file" in err
    code, out, err = redq("eval", run, *EVAL, "--json")
    assert code == 2 and len(json.loads(out)["returns"]) == 1


def test_a_fifo_as_eval_results_is_refused_not_waited_on(room):
    run, _, _ = room
    os.mkfifo(run / "eval_results.jsonl")
    code, _, err = redq("eval", run, *EVAL)
    one_line_error(code, err)
    assert "is not a regular file" in err


# ---------------------------------------------------------------- publish: names claimed atomically


def test_outputs_finishing_at_once_get_distinct_names_and_none_is_replaced(tmp_path):
    from redq_cli.errors import RunError
    from redq_cli.runs.durable import write_new

    (tmp_path / "out.png").write_bytes(b"the user's")
    names: list[Path] = []

    def one(k: int) -> None:
        names.append(write_new(tmp_path / "out.png", f"render {k}".encode()))

    threads = [threading.Thread(target=one, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(names)) == 8 and (tmp_path / "out.png").read_bytes() == b"the user's"
    assert sorted(p.read_bytes() for p in names) == sorted(f"render {k}".encode() for k in range(8))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left
    with pytest.raises(RunError, match="exists; choose another --out"):
        write_new(tmp_path / "out.png", b"x", numbered=False)


FULL_DISK = """
import resource, signal, sys
import numpy as np
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
# every file stops at 8 KiB, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))
from redq_cli.errors import OutputWriteError
from redq_cli.train.video import Mp4Writer
try:
    with Mp4Writer(sys.argv[1], 25) as writer:
        for k in range(60):
            writer.append(np.random.default_rng(k).integers(0, 255, (64, 64, 3), dtype=np.uint8))
except OutputWriteError as exc:
    print("refused:", exc)
else:
    print("published", writer.path)
"""


def test_a_video_the_disk_cannot_hold_is_an_error_and_leaves_no_file(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(tmp_path / "v.mp4")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert proc.stdout.startswith("refused:") and "frames" in proc.stdout, proc.stdout + proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_complete_video_is_published_and_checked(tmp_path):
    from redq_cli.train.video import Mp4Writer, frames_in

    (tmp_path / "v.mp4").write_bytes(b"the user's")
    with Mp4Writer(tmp_path / "v.mp4", 25) as writer:
        for k in range(10):
            writer.append(np.full((32, 48, 3), 20 * k, dtype=np.uint8))
    assert writer.path == tmp_path / "v-1.mp4" and frames_in(writer.path) == 10
    assert (tmp_path / "v.mp4").read_bytes() == b"the user's"


# ---------------------------------------------------------------- sweeps: one at a time, contained

SWEEP = [
    "sweep",
    "--algo",
    "sac",
    "--env",
    "Pendulum-v1",
    "--seeds",
    "3",
    "--steps",
    "300",
    "--name",
    "sw",
]


def test_a_second_sweep_on_the_same_folder_is_refused(tmp_path):
    sweep = tmp_path / "sw"
    sweep.mkdir()
    (sweep / ".lock").write_text(f"{socket.gethostname()} {os.getpid()}")  # a live process holds it
    code, _, err = redq(*SWEEP, "--runs-dir", tmp_path)
    one_line_error(code, err)
    assert "is being run as a sweep by process" in err and sorted(
        p.name for p in sweep.iterdir()
    ) == [".lock"]


@pytest.mark.parametrize("manifest", ["[1, 2", "[]", '{"runs": 5}', '{"runs": [{"status": "x"}]}'])
def test_a_damaged_sweep_manifest_is_one_line_and_left_as_it_is(tmp_path, manifest):
    sweep = tmp_path / "sw"
    sweep.mkdir()
    (sweep / "manifest.json").write_text(manifest)
    code, _, err = redq(*SWEEP, "--runs-dir", tmp_path)
    one_line_error(code, err)
    assert "manifest.json" in err and (sweep / "manifest.json").read_text() == manifest


def test_a_sweep_log_is_never_written_through_a_link(tmp_path):
    from redq_cli.sweep.backends import execute_job

    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "notes.txt").write_text("mine")
    for how in ("folder", "file"):
        sweep = tmp_path / f"sw-{how}"
        sweep.mkdir()
        if how == "folder":
            (sweep / "logs").symlink_to(outside)
        else:
            (sweep / "logs").mkdir()
            (sweep / "logs" / "run.log").symlink_to(outside / "notes.txt")
        told = queue.Queue()
        result = execute_job(
            {"name": "run", "sweep_dir": str(sweep), "config": {}, "action": "start"}, told
        )
        assert result["status"] == "failed" and "cannot write its log" in result["error"]
        # the sweep is told, or it waits for this run forever
        # (a local sweep hands out work on "done")
        assert told.get_nowait() == ("done", "run", result)
    assert (
        sorted(p.name for p in outside.iterdir()) == ["notes.txt"]
        and (outside / "notes.txt").read_text() == "mine"
    )


@pytest.mark.parametrize("how", ["folder", "file", "fifo"])
def test_a_sweep_with_a_linked_or_odd_log_is_refused_before_any_run_starts(tmp_path, how):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "notes.txt").write_text("mine")
    sweep = tmp_path / "sw"
    sweep.mkdir()
    if how == "folder":
        (sweep / "logs").symlink_to(outside)
    else:
        (sweep / "logs").mkdir()
        log = sweep / "logs" / "SAC_alphaauto-Pendulum-s3.log"
        log.symlink_to(outside / "notes.txt") if how == "file" else os.mkfifo(log)
    code, _, err = redq(*SWEEP, "--runs-dir", tmp_path)
    one_line_error(code, err)  # exit 2 from the sweep itself, not exit 1 with a failed run per log
    assert "leads outside" in err or "not a regular file" in err, err
    assert sorted(p.name for p in sweep.iterdir() if p.name != ".lock") == [
        "logs"
    ]  # no run folder, no manifest
    assert (
        sorted(p.name for p in outside.iterdir()) == ["notes.txt"]
        and (outside / "notes.txt").read_text() == "mine"
    )


def test_a_sweep_refuses_a_linked_tensorboard_folder_of_a_run_it_would_resume(tmp_path):
    from redq_cli.errors import UnsafePath
    from redq_cli.sweep.command import check_output_paths

    (tmp_path / "outside").mkdir()
    run = tmp_path / "sw" / "run"
    run.mkdir(parents=True)
    (run / "tensorboard").symlink_to(tmp_path / "outside")
    check_output_paths(
        tmp_path / "sw", ["run"], tensorboard=False
    )  # not opened without --tensorboard
    with pytest.raises(UnsafePath, match="leads outside"):
        check_output_paths(tmp_path / "sw", ["run"], tensorboard=True)
    assert not any((tmp_path / "outside").iterdir())


def test_set_aside_never_moves_a_run_through_a_linked_discarded(tmp_path):
    from redq_cli.errors import UnsafePath
    from redq_cli.sweep.planning import set_aside

    (tmp_path / "outside").mkdir()
    sweep = tmp_path / "sw"
    (sweep / "run").mkdir(parents=True)
    (sweep / ".discarded").symlink_to(tmp_path / "outside")
    with pytest.raises(UnsafePath):
        set_aside(sweep / "run")
    assert (sweep / "run").is_dir() and list((tmp_path / "outside").iterdir()) == []


def test_training_videos_and_tensorboard_stay_inside_the_run(room):
    from redq_cli.errors import UnsafePath
    from redq_cli.train.tracking import TensorBoardEvents
    from redq_cli.train.video import record_training_video

    run, outside, before = room
    for sub in ("videos", "tensorboard"):
        target = run / sub
        if target.is_dir():
            target.rmdir()
        target.symlink_to(outside)
    warnings: list[str] = []
    assert record_training_video(run, None, None, 100, "cpu", warn=warnings.append) is None
    assert "leads outside the run folder" in warnings[0]
    with pytest.raises(UnsafePath):
        TensorBoardEvents().run_started(run, None, 0)
    assert snapshot(outside) == before
