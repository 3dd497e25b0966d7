"""A run stopped in the moment after its folder appears, before any checkpoint
(docs/reliability.md, second pass).

Two mechanisms, each with a test that fails without it: `redq train` takes the signals over before
it creates the folder (train/session.py `start_run`), so a SIGTERM right after the folder appears
ends as any interruption does, with a checkpoint and exit 130; and a run folder that never saved a
checkpoint (killed outright) resumes from step 0 with its recorded config (train/session.py
`never_trained`) instead of being a folder nothing can resume.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT, TINY, copy_run, redq

from redq_cli.runs.csv_logs import read_csv_rows

STEPS = 300

# The real entry point (`redq`'s console script is redq_cli.__main__:run) with an audit hook that
# sends this process SIGTERM at the first thing it opens inside the new run folder: right after the
# folder appears, before its config.json is written and long before the first checkpoint.
SIGTERM_AT_THE_NEW_FOLDER = """
import os, signal, sys
runs = os.path.realpath(sys.argv[1])
sent = []
def hook(event, args):
    if event == "open" and not sent and isinstance(args[0], str):
        parent = os.path.dirname(os.path.dirname(os.path.realpath(args[0])))
        if parent == runs:
            sent.append(args[0])
            os.kill(os.getpid(), signal.SIGTERM)
sys.addaudithook(hook)
sys.argv = ["redq", *sys.argv[2:]]
from redq_cli.__main__ import run
run()
"""


@pytest.mark.slow  # a SIGTERM to a `python -m redq_cli train` process, then a resume
def test_sigterm_right_after_the_folder_appears_ends_with_a_checkpoint_that_resume_continues(
    tmp_path,
):
    runs = tmp_path / "runs"
    args = [
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        str(STEPS),
        "--seed",
        "3",
        "--name",
        "run",
        "--runs-dir",
        str(runs),
        *TINY,
    ]
    proc = subprocess.run(
        [sys.executable, "-c", SIGTERM_AT_THE_NEW_FOLDER, str(runs), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    run = runs / "run"
    assert proc.returncode == 130, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert f"resume with: redq resume {run}" in proc.stdout
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "interrupted" and status["sessions"][0]["outcome"] == "interrupted"
    saved = json.loads((run / "config.json").read_text())

    code, out, err = redq("resume", run, "--quiet")  # the follow-up the interrupted command names
    assert code == 0, (out, err)
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["step"] == STEPS
    assert [s["outcome"] for s in status["sessions"]] == ["interrupted", "finished"]
    after = json.loads((run / "config.json").read_text())
    assert after == saved  # nothing the first command recorded was lost or changed
    assert (run / "checkpoints" / "latest").read_text().strip() == f"step-{STEPS:010d}"


def without_checkpoints(run):
    for entry in (run / "checkpoints").iterdir():
        shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
    return run


def test_a_run_folder_that_never_saved_a_checkpoint_resumes_from_step_0(small_run, tmp_path):
    run = without_checkpoints(
        copy_run(small_run, tmp_path)
    )  # as if killed (SIGKILL, power) before its first save
    status = json.loads((run / "status.json").read_text())
    (run / "status.json").write_text(
        json.dumps({"sessions": status["sessions"][:1], "state": "running"})
    )
    saved = (run / "config.json").read_text()
    code, out, err = redq("resume", run, "--quiet")
    assert code == 0, (out, err)
    assert "has no checkpoint yet" in out and "from step 0" in out
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["step"] == STEPS
    assert (run / "config.json").read_text() == saved
    steps = [int(float(r["step"])) for r in read_csv_rows(run / "episodes.csv")]
    assert steps == sorted(set(steps)), "episodes of the lost session and of the new one are mixed"


def test_a_run_whose_checkpoints_were_set_aside_is_not_restarted_from_step_0(small_run, tmp_path):
    run = copy_run(small_run, tmp_path)
    checkpoints = run / "checkpoints"
    for entry in checkpoints.iterdir():
        if entry.name.startswith("step-"):
            os.rename(entry, checkpoints / f"corrupt-{entry.name}-0000")
        elif entry.is_file():
            entry.unlink()
    code, out, err = redq("resume", run, "--quiet")
    assert code == 2 and "no checkpoint to resume from" in err, (out, err)
    assert "from step 0" not in out


def test_a_record_of_a_finished_run_is_not_restarted_from_step_0(small_run, tmp_path):
    """No checkpoint, but status.json records its steps (what `redq records restore` gives): resume
    refuses it instead of training it again from step 0 over its logs."""
    run = without_checkpoints(copy_run(small_run, tmp_path))
    logs = (run / "episodes.csv").read_bytes()
    code, out, err = redq("resume", run, "--steps", "400", "--quiet")
    assert code == 2 and "no checkpoint to resume from" in err, (out, err)
    assert (run / "episodes.csv").read_bytes() == logs
