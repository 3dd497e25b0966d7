"""Records, third pass (issue 41, items 1-4): publishing and carrying records, read by the real
entry point.

Each test is one attack class: a save that destroys what it saves (same or swapped folders, a kill
between the renames that replace a record or before the ledger is written, two saves sharing a
ledger), a result that is not what it says (a damaged final checkpoint, a record missing a file, a
damaged config.json), a damaged neighbour condemning healthy files (a CSV with a huge field or bytes
that are not UTF-8, one bad run among many), and silence or tracebacks from `records restore` and
`records chapters`. Kills and races are injected at exact points with Python audit hooks in a child
process (os._exit at the n-th rename, a pause at the ledger's open), so no test passes by luck.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from conftest import ROOT, redq
from helpers import a_sweep, rolled_back, sweep_name

from testkit.fault_points import KILL_AT_RENAME, child, two_saves_at_once
from testkit.hostile import snapshot

STUDY_RUN = "SAC_alpha0.05-LunarLander-s0"  # a run of the LunarLander study's table1-sac chapter


def save(sweep: Path, kept: Path, *extra):
    return redq("records", "save", sweep, "--to", kept, *extra)


def one_error_line(ran) -> bool:
    return (
        "Traceback" not in ran.stdout + ran.stderr
        and len([line for line in ran.stderr.splitlines() if line.startswith("error:")]) == 1
    )


def user_files(run: Path) -> None:
    """What a user makes in a run or record folder: videos, frames, eval results, notes."""
    (run / "videos").mkdir(exist_ok=True)
    (run / "videos" / "episode-0.mp4").write_bytes(b"a video of the user's")
    (run / "frames").mkdir(exist_ok=True)
    (run / "frames" / "0000.png").write_bytes(b"a frame of the user's")
    (run / "eval_results.jsonl").write_text('{"mean": 1.0}\n')
    (run / "notes.txt").write_text("mine\n")


def an_interrupted_run_with_its_checkpoints(small_run: Path, run: Path) -> Path:
    """A copy of the small run stopped at step 200 with its checkpoints at 100, 150 and 200
    (a live run)."""
    shutil.copytree(small_run, run, symlinks=True)
    shutil.rmtree(run / "checkpoints" / "step-0000000300")
    (run / "checkpoints" / "latest").write_text("step-0000000200")
    status = json.loads((run / "status.json").read_text())
    (run / "status.json").write_text(json.dumps({**status, "state": "interrupted", "step": 200}))
    return run


# --------------------------------------------------------------- a save that destroys what it saves


def test_a_save_or_restore_never_writes_where_it_reads(small_run, tmp_path):
    sweep = a_sweep(small_run, tmp_path)
    for run in sweep.iterdir():
        user_files(run)
    (tmp_path / "alias").symlink_to(sweep, target_is_directory=True)
    before = snapshot(tmp_path)
    for destination in (
        sweep,
        sweep / "records",
        tmp_path,
        tmp_path / "alias",
        tmp_path / "alias" / "x",
    ):
        refused = save(sweep, destination)
        assert refused.returncode == 2 and one_error_line(refused), (destination, refused)
        assert "never writes where it reads" in refused.stderr
        assert snapshot(tmp_path) == before, destination
    assert save(sweep, tmp_path / "kept").returncode == 0
    before = snapshot(tmp_path)
    for destination in (tmp_path / "kept", tmp_path / "kept" / "again"):
        refused = redq("records", "restore", tmp_path / "kept", "--to", destination)
        assert refused.returncode == 2 and one_error_line(refused), (destination, refused)
        assert snapshot(tmp_path) == before, destination


def test_a_swapped_save_replaces_no_run_and_deletes_nothing_a_user_made(small_run, tmp_path):
    sweep, kept = tmp_path / "runs", tmp_path / "kept"
    shutil.copytree(small_run, sweep / sweep_name(small_run), symlinks=True)
    live = an_interrupted_run_with_its_checkpoints(small_run, sweep / "unfinished")
    for run in sweep.iterdir():
        user_files(run)
    assert save(sweep, kept).returncode == 0
    before = snapshot(sweep)
    swapped = save(kept, sweep)  # the folders the wrong way round
    assert swapped.returncode == 1 and one_error_line(swapped), swapped
    assert f"refused {live.name}" in swapped.stdout and "not a record" in swapped.stdout
    assert snapshot(sweep) == before

    # A record replaced by a later save keeps what the user made in it (frames of a carried record).
    user_files(kept / "unfinished")
    shutil.rmtree(live)
    shutil.copytree(small_run, live, symlinks=True)  # the run finished
    saved = save(sweep, kept)
    assert saved.returncode == 0, saved
    for made in ("videos/episode-0.mp4", "frames/0000.png", "eval_results.jsonl", "notes.txt"):
        assert (kept / "unfinished" / made).is_file(), made
    assert not (kept / "unfinished" / "checkpoints").exists()  # the carried state went, as promised
    assert not [p for p in kept.iterdir() if p.name.startswith(".")]


def carried_then_finished(small_run: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A sweep whose `unfinished` run was carried into kept/ and has finished since
    (a save replaces it)."""
    sweep, kept = a_sweep(small_run, tmp_path), tmp_path / "kept"
    assert save(sweep, kept, "--ledger", tmp_path / "ledger.json").returncode == 0
    user_files(kept / "unfinished")
    shutil.rmtree(sweep / "unfinished")
    shutil.copytree(small_run, sweep / "unfinished", symlinks=True)
    return sweep, kept


def test_a_kill_at_any_rename_of_a_replace_loses_no_record(small_run, tmp_path):
    sweep, template = carried_then_finished(small_run, tmp_path)
    for nth in range(1, 12):
        kept, ledger = tmp_path / f"kept-{nth}", tmp_path / f"ledger-{nth}.json"
        shutil.copytree(template, kept, symlinks=True)
        shutil.copy(tmp_path / "ledger.json", ledger)
        killed = child(
            KILL_AT_RENAME,
            "folder",
            kept,
            nth,
            "records",
            "save",
            sweep,
            "--to",
            kept,
            "--ledger",
            ledger,
        )
        restored = redq("records", "restore", kept, "--to", tmp_path / f"fresh-{nth}")
        context = f"killed at rename {nth} (exit {killed.returncode})\n{killed.stderr}\n{restored}"
        assert restored.returncode == 0, context
        assert sorted(p.name for p in (tmp_path / f"fresh-{nth}").iterdir()) == sorted(
            [sweep_name(small_run), "unfinished"]
        ), context
        assert (kept / "unfinished" / "notes.txt").is_file(), context  # the user's file survives
        assert not [p for p in kept.iterdir() if p.name.startswith(".")], context
        if killed.returncode == 137:
            assert "recovered unfinished" in restored.stdout, context
        else:
            assert killed.returncode == 0, context
            assert nth > 1
            break
    else:
        pytest.fail("the save was killed at every rename")


def test_a_kill_before_the_ledger_is_written_is_counted_by_the_next_save(small_run, tmp_path):
    sweep = a_sweep(small_run, tmp_path)
    clean = save(sweep, tmp_path / "clean", "--ledger", tmp_path / "clean.json")
    assert clean.returncode == 0
    counted = json.loads((tmp_path / "clean.json").read_text())["total_bytes"]
    ledger = tmp_path / "ledger.json"
    killed = child(
        KILL_AT_RENAME,
        "onto",
        ledger,
        1,
        "records",
        "save",
        sweep,
        "--to",
        tmp_path / "kept",
        "--ledger",
        ledger,
    )
    assert killed.returncode == 137 and not ledger.exists(), killed
    manifest = tmp_path / "kept" / "unfinished" / "record.json"
    landed = json.loads(manifest.read_text())["carry"] if manifest.is_file() else None
    again = save(sweep, tmp_path / "kept", "--ledger", ledger)
    carries = json.loads(ledger.read_text())["carries"]
    assert sum(c["bytes"] for c in carries) >= counted, (again, carries)  # the carry is counted
    assert again.returncode == 0 and "recovered unfinished" in again.stdout, again
    # the carry that landed is counted once, as it was published, then the rerun's own
    # (its manifest only)
    assert [c["run"] for c in carries] == ["unfinished", "unfinished"] and carries[0] == landed
    assert abs(landed["bytes"] - counted) < counted // 50 and carries[1]["bytes"] < counted // 20


@pytest.mark.slow  # two `records save` processes at once, each importing torch
def test_two_saves_sharing_a_ledger_lose_no_entry(small_run, tmp_path):
    ledger = tmp_path / "ledger.json"
    ledger.write_text(json.dumps({"carries": [{"run": "earlier", "bytes": 10}]}))
    sweeps = []
    for side in ("a", "b"):
        sweep = tmp_path / side / "runs"
        rolled_back(Path(shutil.copytree(small_run, sweep / f"run-{side}", symlinks=True)))
        sweeps.append(sweep)
    results = two_saves_at_once(
        ledger,
        [sweeps[0], "--to", tmp_path / "a" / "kept"],
        [sweeps[1], "--to", tmp_path / "b" / "kept"],
        tmp_path,
    )
    assert [code for code, _ in results] == [0, 0], results
    runs = sorted(e["run"] for e in json.loads(ledger.read_text())["carries"])
    assert runs == ["earlier", "run-a", "run-b"], results


# --------------------------------------------------------------- a result that is not what it says


def test_a_damaged_final_checkpoint_is_named_and_published_only_when_asked(small_run, tmp_path):
    sweep, kept = a_sweep(small_run, tmp_path, unfinished=False), tmp_path / "kept"
    name = sweep_name(small_run)
    state = sweep / name / "checkpoints" / "step-0000000300" / "state.pt"
    state.write_bytes(state.read_bytes()[:-100])
    refused = save(sweep, kept)
    assert refused.returncode == 1 and one_error_line(refused), refused
    assert f"refused {name}" in refused.stdout and "step-0000000300" in refused.stdout
    assert not (kept / name).exists()
    fell_back = save(sweep, kept, "--fall-back")
    assert fell_back.returncode == 0, fell_back
    assert "step-0000000300" in fell_back.stdout and "policy of step 200" in fell_back.stdout
    assert json.loads((kept / name / "policy.json").read_text())["step"] == 200
    manifest = json.loads((kept / name / "record.json").read_text())
    assert manifest["policy_step"] == 200 and manifest["step"] == 300
    assert (
        "policy of step 200" in redq("records", "restore", kept, "--to", tmp_path / "fresh").stdout
    )


def test_the_published_policy_step_is_recorded_and_shown(small_run, tmp_path):
    sweep, kept = a_sweep(small_run, tmp_path, unfinished=False), tmp_path / "kept"
    saved = save(sweep, kept)
    assert saved.returncode == 0 and "policy of step 300" in saved.stdout
    assert (
        json.loads((kept / sweep_name(small_run) / "record.json").read_text())["policy_step"] == 300
    )


def a_study_record(small_run: Path, tmp_path: Path) -> Path:
    """A records folder holding one finished record under a LunarLander study run's name."""
    kept = tmp_path / "kept"
    assert save(a_sweep(small_run, tmp_path, unfinished=False), kept).returncode == 0
    os.rename(kept / sweep_name(small_run), kept / STUDY_RUN)
    return kept


# A plan with STUDY_RUN in its one part, for `records progress` (sweep/plan_progress.py).
PLAN = (
    "parts = [{ name = 'p', runs = [{ algo = 'sac', alpha = 0.05, steps = 100_000, seeds = '0' }] "
    "}]"
)


def chapters(records: Path, *extra):
    (records.parent / "plan.toml").write_text(PLAN + "\n")
    return redq("records", "progress", records, "--plan", records.parent / "plan.toml", *extra)


def finished_in_chapters(ran) -> list[str]:
    return [n for c in json.loads(ran.stdout) for n in c["finished"]]


@pytest.mark.parametrize("lost", ["episodes.csv", "policy.pt", "status.json"])
def test_a_record_missing_a_file_is_refused_by_every_reader(small_run, tmp_path, lost):
    kept = a_study_record(small_run, tmp_path)
    assert finished_in_chapters(chapters(kept)) == [STUDY_RUN]
    (kept / STUDY_RUN / lost).unlink()
    restored = redq("records", "restore", kept, "--to", tmp_path / "fresh")
    assert restored.returncode == 1 and one_error_line(restored), restored
    assert f"refused {STUDY_RUN}" in restored.stdout and lost in restored.stdout
    assert not (tmp_path / "fresh" / STUDY_RUN).exists()
    read = chapters(kept)
    assert read.returncode == 1 and one_error_line(read) and lost in read.stderr, read
    assert finished_in_chapters(read) == []


def test_an_old_record_without_a_manifest_still_restores_and_a_half_one_is_refused(tmp_path):
    old = next(
        p
        for p in sorted((ROOT / "docs" / "results" / "lunar" / "runs").iterdir())
        if (p / "policy.pt").is_file()
    )
    kept = tmp_path / "kept"
    shutil.copytree(old, kept / old.name)
    assert redq("records", "restore", kept, "--to", tmp_path / "fresh").returncode == 0
    (kept / old.name / "policy.pt").unlink()  # policy.json names a policy that is not there
    refused = redq("records", "restore", kept, "--to", tmp_path / "again")
    assert refused.returncode == 1 and "policy.pt" in refused.stdout, refused


def test_a_damaged_config_json_is_not_published_and_the_others_are(small_run, tmp_path):
    sweep, kept = a_sweep(small_run, tmp_path, unfinished=False), tmp_path / "kept"
    damaged = shutil.copytree(small_run, sweep / "0-damaged", symlinks=True)
    (damaged / "config.json").write_text('{"env_id": 5')
    saved = save(sweep, kept)
    assert saved.returncode == 1 and one_error_line(saved), saved
    assert "refused 0-damaged" in saved.stdout and "config.json" in saved.stdout
    assert (
        not (kept / "0-damaged").exists() and (kept / sweep_name(small_run) / "policy.pt").is_file()
    )


# --------------------------------------------------------------- a damaged neighbour condemns none


def damage_csv(path: Path) -> int:
    """Two bad lines appended to a run's CSV; the number of the first."""
    first = len(path.read_bytes().splitlines()) + 1
    with open(path, "ab") as fh:
        fh.write(b"300,2," + b"9" * 200_000 + b",200,1.0\n")  # a field over the csv module's 128 KB
        fh.write(b"300,3,\xff\xfe-1.0,200,1.0\n")  # bytes that are not UTF-8
    return first


def test_a_damaged_csv_never_condemns_a_healthy_checkpoint(small_run, tmp_path):
    run = shutil.copytree(small_run, tmp_path / "runs" / "run", symlinks=True)
    damage_csv(run / "episodes.csv")
    checkpoints = sorted(p.name for p in (run / "checkpoints").glob("step-*"))
    resumed = redq("resume", run, "--steps", "400", "--quiet")
    assert resumed.returncode == 0, resumed
    assert not list((run / "checkpoints").glob("corrupt-*"))
    assert set(checkpoints) <= {p.name for p in (run / "checkpoints").glob("step-*")}
    assert (
        "episodes.csv" in resumed.stderr + resumed.stdout
        and "line" in resumed.stderr + resumed.stdout
    )


def test_ls_and_plot_read_past_a_damaged_csv_naming_its_run_and_line(small_run, tmp_path):
    sweep = a_sweep(small_run, tmp_path, unfinished=False)
    damaged = shutil.copytree(small_run, sweep / "damaged", symlinks=True)
    line = damage_csv(damaged / "episodes.csv")
    listed = redq("ls", sweep, "--json")
    assert listed.returncode == 0, listed
    assert sorted(r["name"] for r in json.loads(listed.stdout)) == sorted(
        [sweep_name(small_run), "damaged"]
    )
    assert (
        "damaged/episodes.csv" in listed.stderr
        and f"line {line} " in listed.stderr
        and f"line {line + 1} " in listed.stderr
    )
    plotted = redq("plot", sweep, "--out", tmp_path / "curves.png", "--json")
    assert plotted.returncode == 0 and (tmp_path / "curves.png").is_file(), plotted
    assert "damaged/episodes.csv" in plotted.stderr


def test_records_save_goes_on_past_a_bad_run_and_names_it(small_run, tmp_path):
    sweep, kept = a_sweep(small_run, tmp_path), tmp_path / "kept"
    bad = shutil.copytree(small_run, sweep / "0-bad", symlinks=True)
    (tmp_path / "secret").write_text("not a log\n")
    (bad / "episodes.csv").unlink()
    (bad / "episodes.csv").symlink_to(tmp_path / "secret")
    saved = save(sweep, kept)
    assert saved.returncode == 1 and one_error_line(saved), saved
    assert "refused 0-bad" in saved.stdout and "0-bad" in saved.stderr
    assert sorted(p.name for p in kept.iterdir()) == sorted([sweep_name(small_run), "unfinished"])


# --------------------------------------------------------------- silence and tracebacks


def test_restore_names_every_record_it_cannot_read(small_run, tmp_path):
    kept = a_study_record(small_run, tmp_path)
    elsewhere = shutil.copytree(kept / STUDY_RUN, tmp_path / "elsewhere" / "linked")
    (kept / "linked").symlink_to(elsewhere, target_is_directory=True)
    (kept / "empty").mkdir()
    (kept / "stray.txt").write_text("not a record\n")
    restored = redq("records", "restore", kept, "--to", tmp_path / "fresh")
    assert restored.returncode == 1 and one_error_line(restored), restored
    for name in ("linked", "empty", "stray.txt"):
        assert f"refused {name}" in restored.stdout, name
    assert sorted(p.name for p in (tmp_path / "fresh").iterdir()) == [STUDY_RUN]


def test_chapters_refuses_what_is_no_study_record_folder_and_never_reads_through_a_link(
    small_run, tmp_path
):
    for where in (tmp_path / "none", tmp_path / "file"):
        (tmp_path / "file").write_text("")
        ran = chapters(where)
        assert ran.returncode == 2 and one_error_line(ran) and ran.stdout == "", (where, ran)
    kept = a_study_record(small_run, tmp_path)
    without = redq("records", "progress", kept, "--plan", tmp_path / "none.toml")
    assert without.returncode == 2 and one_error_line(without) and without.stdout == "", without
    linked = tmp_path / "linked"
    linked.mkdir()
    (linked / STUDY_RUN).symlink_to(kept / STUDY_RUN, target_is_directory=True)
    read = chapters(linked)
    assert read.returncode == 1 and one_error_line(read) and "symbolic link" in read.stderr, read
    assert finished_in_chapters(read) == []


def test_chapters_on_a_damaged_status_json_answers_in_one_line(small_run, tmp_path):
    kept = a_study_record(small_run, tmp_path)
    (kept / STUDY_RUN / "status.json").write_text('["not", "an", "object"]')
    read = chapters(kept, "--markdown")
    assert read.returncode == 1 and one_error_line(read) and "status.json" in read.stderr, read


@pytest.mark.parametrize("cap", ["nan", "inf", "-1", "-inf"])
def test_cap_mb_must_be_a_finite_size(small_run, tmp_path, cap):
    sweep = a_sweep(small_run, tmp_path)
    refused = save(sweep, tmp_path / "kept", "--cap-mb", cap)
    assert refused.returncode == 2 and one_error_line(refused) and "--cap-mb" in refused.stderr, (
        refused
    )
    assert not (tmp_path / "kept").exists()


def test_restore_to_a_file_and_a_run_name_too_long_for_a_record_answer_in_one_line(
    small_run, tmp_path
):
    sweep, kept = a_sweep(small_run, tmp_path, unfinished=False), tmp_path / "kept"
    long_name = "x" * 250
    shutil.copytree(small_run, sweep / long_name, symlinks=True)
    saved = save(sweep, kept)
    assert saved.returncode == 1 and one_error_line(saved), saved
    assert f"refused {long_name}: its name is 250 bytes" in saved.stdout
    assert "Errno" not in saved.stdout + saved.stderr
    (tmp_path / "a-file").write_text("mine\n")
    refused = redq("records", "restore", kept, "--to", tmp_path / "a-file")
    assert refused.returncode == 2 and one_error_line(refused), refused
    assert (tmp_path / "a-file").read_text() == "mine\n"
