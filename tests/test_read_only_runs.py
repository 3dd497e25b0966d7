"""Published records and run folders that are not writable are read-only to `eval`, `render`,
`watch` and `plot` (runs/read_only.py): their outputs go to redq-output/<folder name>/ under the
current folder, as the note each command prints says, or to --out.

The first test runs the real commands on records committed under docs/results/ (nothing copied)
and asks git whether anything there changed. A read-only run folder is tested two ways: chmod a-w,
which as root (these tests run as root) stops no write, so it proves the tool honours the mode
bits itself; and a real read-only bind mount, where every write fails (EROFS), when the machine
lets the test mount one.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest
from conftest import ROOT, copy_run, redq

from redq_cli.runs.published import POLICY_META
from redq_cli.runs.read_only import POLICY_MARKER, is_published_record, read_only_reason

LUNAR = ROOT / "docs" / "results" / "lunar" / "runs"
WITH_POLICY = LUNAR / "SAC_alpha0.2-LunarLander-s0", LUNAR / "SAC_alpha0.05-LunarLander-s3"
WITHOUT_POLICY = LUNAR / "SAC_alpha0.05-LunarLander-s0"  # recorded before records kept their policy
FOLDER_OF_RECORDS = ROOT / "docs" / "results" / "bipedal" / "runs"
CHEAP = ["--episodes", "1", "--max-steps", "5"]


def git_status(*paths: Path) -> str:
    """`git status --porcelain --ignored` of `paths`: changed, new and ignored files alike."""
    command = ["git", "status", "--porcelain", "--ignored", "--untracked-files=all", "--", *paths]
    return subprocess.run(
        list(map(str, command)), cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout


def contents(folder: Path) -> dict[str, str]:
    """Every file under `folder` by its relative path, as its sha256."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def home(cwd: Path, run: Path) -> Path:
    return cwd / "redq-output" / run.name


@pytest.fixture
def committed_records():
    """The records these tests read, as git has them; skipped outside a git checkout."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs the repository's git checkout")
    records = [*WITH_POLICY, WITHOUT_POLICY, FOLDER_OF_RECORDS]
    assert git_status(*records) == "", "the records were changed before the test"
    before = {r: contents(r) for r in records}
    yield records
    assert {r: contents(r) for r in records} == before


@pytest.mark.slow  # plays, renders and plots ten committed records (LunarLander and BipedalWalker)
def test_every_command_on_committed_records_leaves_git_status_clean(
    committed_records, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    first, second = WITH_POLICY
    code, out, err = redq("eval", first, *CHEAP)
    assert code == 0, err
    assert f"its outputs go to redq-output/{first.name}/" in out
    lines = (home(tmp_path, first) / "eval_results.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["step"] == 100000
    jsonl = tmp_path / "mine" / "scores.jsonl"
    code, out, err = redq("eval", first, *CHEAP, "--json", "--out", jsonl)
    assert code == 0 and "note:" not in err + out, err  # --out given: nothing redirected or said
    assert json.loads(jsonl.read_text())["returns"] == json.loads(out)["returns"]

    code, out, err = redq("render", first, "--frames", "--video", *CHEAP)
    assert code == 0, err
    assert [p.suffix for p in (home(tmp_path, first) / "frames").iterdir()] == [".png"]
    assert [p.suffix for p in (home(tmp_path, first) / "videos").iterdir()] == [".mp4"]
    code, out, err = redq("render", "--grid", first, second, *CHEAP)
    assert code == 0, err
    assert (home(tmp_path, first) / "videos" / "grid-LunarLander-2runs-ep0.mp4").is_file()
    code, out, err = redq("render", second, "--frames", *CHEAP, "--out", tmp_path / "strip.png")
    assert code == 0 and (tmp_path / "strip.png").is_file(), err

    code, out, err = redq("watch", first, *CHEAP, env={"SDL_VIDEODRIVER": "dummy"})
    assert code == 0 and "episode 0" in out, err

    for folder in (WITHOUT_POLICY, FOLDER_OF_RECORDS):  # plot's default: the first folder
        code, out, err = redq("plot", folder, "--markdown")
        assert code == 0, err
        assert f"its outputs go to redq-output/{folder.name}/" in err
        assert {p.name for p in home(tmp_path, folder).iterdir()} == {
            "curves.png",
            "curves-hours.png",
            "curves-time.png",
        }
    assert git_status(*committed_records) == ""


def test_a_run_folder_without_write_permission_keeps_its_files(small_run, tmp_path, monkeypatch):
    run = copy_run(small_run, tmp_path / "copy")
    before = contents(run)
    run.chmod(0o555)
    try:
        # As root os.access says yes and a write would succeed: only the mode bits say read-only.
        assert os.geteuid() != 0 or os.access(run, os.W_OK)
        assert read_only_reason(run) == "not writable"
        monkeypatch.chdir(tmp_path)
        code, out, err = redq("eval", run, "--episodes", "1", "--max-steps", "3")
        assert code == 0 and "not writable, which redq only reads" in out, err
        assert (home(tmp_path, run) / "eval_results.jsonl").is_file()
        code, out, err = redq("render", run, "--frames", "--max-steps", "3")
        assert code == 0 and list((home(tmp_path, run) / "frames").glob("*.png")), err
    finally:
        run.chmod(0o755)
    assert contents(run) == before


@pytest.fixture
def read_only_mount(small_run, tmp_path):
    """A copy of the small run seen through a read-only bind mount (skipped where the machine
    refuses to mount)."""
    run = copy_run(small_run, tmp_path / "copy")
    seen = tmp_path / "mounted" / run.name
    seen.mkdir(parents=True)
    if (
        shutil.which("mount") is None
        or subprocess.run(["mount", "--bind", run, seen], capture_output=True).returncode
    ):
        pytest.skip("this machine does not let the test bind-mount a folder")
    try:
        if subprocess.run(["mount", "-o", "remount,bind,ro", seen], capture_output=True).returncode:
            pytest.skip("this machine does not let the test remount a folder read-only")
        yield run, seen
    finally:
        subprocess.run(["umount", seen], check=True)


def test_a_run_on_a_read_only_mount_sends_its_outputs_elsewhere(
    read_only_mount, tmp_path, monkeypatch
):
    run, seen = read_only_mount
    before = contents(run)
    assert stat.S_IMODE(seen.stat().st_mode) & 0o200  # the bits allow writing, the mount does not
    with pytest.raises(OSError):
        (seen / "probe").write_text("x")  # a real read-only folder, for root too
    monkeypatch.chdir(tmp_path)
    code, out, err = redq("eval", seen, "--episodes", "1", "--max-steps", "3", "--json")
    assert code == 0 and "not writable, which redq only reads" in err, err
    assert (
        json.loads((home(tmp_path, seen) / "eval_results.jsonl").read_text())["returns"]
        == json.loads(out)["returns"]
    )
    code, out, err = redq("render", seen, "--max-steps", "3")
    assert code == 0 and list((home(tmp_path, seen) / "videos").glob("*.mp4")), err
    assert contents(run) == before


def test_a_record_is_known_by_its_policy_or_as_a_finished_run_without_checkpoints(
    small_run, tmp_path
):
    run = copy_run(small_run, tmp_path / "copy")
    assert POLICY_MARKER == POLICY_META
    assert not is_published_record(run) and read_only_reason(run) is None  # a run trained here
    assert is_published_record(WITH_POLICY[0]) and is_published_record(WITHOUT_POLICY)
    shutil.rmtree(run / "checkpoints")
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished"
    assert is_published_record(run)  # training always ends with a checkpoint; a record has none
    (run / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    assert not is_published_record(run)
    (run / "policy.json").write_text("{}")  # the marker alone names a record, damaged or not
    assert is_published_record(run)
    assert read_only_reason(run.parent) == "a folder of published records"


def test_eval_out_that_cannot_be_a_folder_is_one_line_exit_2(small_run, tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("mine\n")
    run = copy_run(small_run, tmp_path / "copy")
    code, out, err = redq("eval", run, "--episodes", "1", "--out", taken)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "taken" in err, err
    assert taken.read_text() == "mine\n"
