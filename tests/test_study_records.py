"""`redq records save|restore`: a study's runs carried across machines through a repository.

The study outlives a working session's machine. What it keeps of a finished run is its record
(config, status, CSVs and its published final policy); an unfinished run is carried with its latest
checkpoint and buffer segments. These tests check the promises: a restored finished run is skipped
by `redq sweep` and reads the same numbers; a record plays and renders like the run; a carried run
resumes to exactly what training in one go gives (same CPU); a later carry adds only new segments;
the cap refuses state; nothing finished is overwritten; links and non-regular files are refused.
"""

from __future__ import annotations

import json
import os
import shutil
import zlib
from pathlib import Path

from conftest import assert_same_run, copy_run, redq
from helpers import a_sweep, rolled_back, run_config, sweep_name

from redq_cli.runs.carry_ledger import Ledger
from redq_cli.sweep.planning import plan_sweep

RECORDS = ["config.json", "episodes.csv", "evals.csv", "status.json"]
PUBLISHED = ["policy.json", "policy.pt"]
MANIFEST = ["record.json"]  # what the record holds (sweep/record_folder.py)


def files_of(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def save(sweep: Path, kept: Path, *extra: str):
    return redq("records", "save", sweep, "--to", kept, *extra)


def test_save_records_finished_runs_with_their_policy_and_carries_the_unfinished(
    small_run, tmp_path
):
    sweep, kept = a_sweep(small_run, tmp_path), tmp_path / "kept"
    saved = save(sweep, kept)
    assert saved.returncode == 0, saved.stderr
    finished = kept / sweep_name(small_run)
    assert sorted(p.name for p in finished.iterdir()) == sorted(RECORDS + PUBLISHED + MANIFEST)
    for name in RECORDS:
        assert (finished / name).read_bytes() == (small_run / name).read_bytes()
    carried = kept / "unfinished"
    assert sorted(p.name for p in carried.iterdir()) == sorted(
        RECORDS + MANIFEST + ["checkpoints"]
    )  # its policy: in there
    assert (carried / "checkpoints" / "step-0000000100" / "state.pt").is_file()
    assert (carried / "checkpoints" / "latest").read_text().strip() == "step-0000000100"
    meta = json.loads((carried / "checkpoints" / "step-0000000100" / "meta.json").read_text())
    # each segment the checkpoint names, as its actions and episode seeds (sweep/replay_carry.py)
    assert sorted(p.name for p in (carried / "checkpoints" / "buffer").iterdir()) == sorted(
        s.replace("seg-", "replay-", 1) for s in meta["buffer_segments"]
    )
    ledger = json.loads((tmp_path / "carry-ledger.json").read_text())
    assert [c["run"] for c in ledger["carries"]] == ["unfinished"] and ledger["total_bytes"] > 0
    assert "carried at step 100" in saved.stdout


def test_a_record_plays_and_renders_like_its_run(small_run, tmp_path, monkeypatch):
    """The published policy gives `redq eval` the returns of the run's latest checkpoint, and
    renders (to redq-output/<record>/: a record is read-only to the tool,
    tests/test_read_only_runs.py)."""
    monkeypatch.chdir(tmp_path)
    kept = tmp_path / "kept"
    assert save(a_sweep(small_run, tmp_path, unfinished=False), kept).returncode == 0
    record = kept / sweep_name(small_run)
    from_record = json.loads(redq("eval", record, "--episodes", "2", "--json", check=True).stdout)
    from_run = json.loads(
        redq(
            "eval", copy_run(small_run, tmp_path / "copy"), "--episodes", "2", "--json", check=True
        ).stdout
    )
    assert (
        from_record["returns"] == from_run["returns"]
        and from_record["step"] == from_run["step"] == 300
    )
    rendered = redq("render", record, "--frames", "--episodes", "1", check=True)
    assert list((tmp_path / "redq-output" / record.name / "frames").glob("*.png")), rendered.stdout
    assert not (record / "frames").exists() and not (record / "eval_results.jsonl").exists()
    refused = redq("eval", record, "--checkpoint", "best")
    assert refused.returncode == 2 and "keeps only its final policy" in refused.stderr
    assert redq("eval", record, "--bias").returncode == 2


def test_a_carried_run_resumes_exactly_after_restore(small_run, tmp_path):
    """Carried at step 100, restored into a fresh sweep folder, resumed: equal to training in one
    go."""
    sweep = tmp_path / "runs"
    rolled_back(shutil.copytree(small_run, sweep / sweep_name(small_run), symlinks=True))
    kept, fresh = tmp_path / "kept", tmp_path / "fresh"
    assert save(sweep, kept).returncode == 0
    restored = redq("records", "restore", kept, "--to", fresh, check=True)
    assert "resumes from step-0000000100" in restored.stdout
    run = fresh / sweep_name(small_run)
    assert [p.action for p in plan_sweep(fresh, [run_config(small_run)])] == ["resume"]
    redq("resume", run, "--quiet", check=True)
    assert_same_run(small_run, run)

    # The run finished: saving again turns its carry into a finished record and removes the state.
    again = save(fresh, kept)
    assert again.returncode == 0, again.stderr
    assert sorted(p.name for p in (kept / run.name).iterdir()) == sorted(
        RECORDS + PUBLISHED + MANIFEST
    )


def test_a_second_carry_adds_only_new_segments(small_run, tmp_path):
    sweep = tmp_path / "runs"
    run = rolled_back(shutil.copytree(small_run, sweep / sweep_name(small_run), symlinks=True), 200)
    kept = tmp_path / "kept"
    assert save(sweep, kept).returncode == 0
    first = files_of(kept / run.name)
    redq("resume", run, "--steps", "300", "--quiet", check=True)
    status = json.loads((run / "status.json").read_text())
    (run / "status.json").write_text(
        json.dumps({**status, "state": "interrupted"})
    )  # as if stopped at 300
    assert save(sweep, kept).returncode == 0
    second = files_of(kept / run.name)
    segments = lambda files: {k: v for k, v in files.items() if "/buffer/" in k}  # noqa: E731
    assert set(segments(first)) < set(segments(second))
    assert all(second[name] == data for name, data in segments(first).items())
    ledger = json.loads((tmp_path / "carry-ledger.json").read_text())["carries"]
    # what git would add: the files that are new or changed since the first carry, compressed
    changed = sum(
        len(zlib.compress(data, 6)) for rel, data in second.items() if first.get(rel) != data
    )
    assert len(ledger) == 2 and ledger[1]["bytes"] == changed
    assert changed < sum(len(zlib.compress(data, 6)) for data in second.values())


def test_the_cap_keeps_the_record_and_policy_only(small_run, tmp_path):
    kept = tmp_path / "kept"
    saved = save(a_sweep(small_run, tmp_path), kept, "--cap-mb", "0.001")
    assert saved.returncode == 0 and "over the cap" in saved.stdout
    assert sorted(p.name for p in (kept / "unfinished").iterdir()) == sorted(
        RECORDS + PUBLISHED + MANIFEST
    )
    assert not (tmp_path / "carry-ledger.json").exists()  # nothing was carried


def test_a_restored_run_is_skipped_by_the_sweep_and_reads_the_same(small_run, tmp_path):
    kept, fresh = tmp_path / "kept", tmp_path / "fresh" / "sweep"
    assert save(a_sweep(small_run, tmp_path, unfinished=False), kept).returncode == 0
    restored = redq("records", "restore", kept, "--to", fresh)
    assert restored.returncode == 0 and f"restored {sweep_name(small_run)}" in restored.stdout
    assert [p.action for p in plan_sweep(fresh, [run_config(small_run)])] == ["skip"]

    def listed(folder: Path) -> dict:
        row = json.loads(redq("ls", folder, "--json", check=True).stdout)[0]
        return {
            k: row[k]
            for k in ("experiment_id", "seed", "step", "last100", "best_eval", "train_hours")
        }

    assert listed(fresh) == listed(small_run.parent)
    again = redq("records", "restore", kept, "--to", fresh)
    assert again.returncode == 0 and "kept" in again.stdout


def test_nothing_finished_is_overwritten_and_a_half_folder_is_not_taken_as_restored(
    small_run, tmp_path
):
    sweep, kept = a_sweep(small_run, tmp_path, unfinished=False), tmp_path / "kept"
    assert save(sweep, kept).returncode == 0
    saved_csv = kept / sweep_name(small_run) / "episodes.csv"
    saved_csv.write_text(saved_csv.read_text() + "changed\n")
    again = save(sweep, kept)
    assert again.returncode == 1 and "nothing overwritten" in again.stdout
    assert saved_csv.read_text().endswith("changed\n")

    target = tmp_path / "fresh"
    (target / sweep_name(small_run)).mkdir(parents=True)  # what an interrupted copy could leave
    restored = redq("records", "restore", kept, "--to", target)
    assert restored.returncode == 1 and "left" in restored.stdout and "kept" not in restored.stdout
    assert list((target / sweep_name(small_run)).iterdir()) == []


def test_links_and_fifos_in_a_record_are_refused(small_run, tmp_path):
    kept = tmp_path / "kept"
    assert save(a_sweep(small_run, tmp_path, unfinished=False), kept).returncode == 0
    record = kept / sweep_name(small_run)
    outside = tmp_path / "secret"
    outside.write_text("not yours")
    (record / "evals.csv").unlink()
    (record / "evals.csv").symlink_to(outside)
    refused = redq("records", "restore", kept, "--to", tmp_path / "fresh")
    assert refused.returncode == 2 and "plain file" in refused.stderr
    assert not (tmp_path / "fresh" / record.name).exists()
    (record / "evals.csv").unlink()
    os.mkfifo(record / "evals.csv")
    refused = redq("records", "restore", kept, "--to", tmp_path / "fresh")
    assert refused.returncode == 2 and "not a regular file" in refused.stderr


def test_missing_folders_exit_2(tmp_path):
    assert save(tmp_path / "none", tmp_path / "kept").returncode == 2
    assert redq("records", "restore", tmp_path / "none", "--to", tmp_path).returncode == 2
    assert redq("records", "copy", tmp_path).returncode == 2


def test_finished_only_carries_nothing(small_run, tmp_path):
    saved = save(a_sweep(small_run, tmp_path), tmp_path / "kept", "--finished-only")
    assert saved.returncode == 0 and "left out unfinished" in saved.stdout
    assert sorted(p.name for p in (tmp_path / "kept").iterdir()) == [sweep_name(small_run)]
    assert not (tmp_path / "carry-ledger.json").exists()


def test_an_unfinished_run_without_a_checkpoint_is_left_out(small_run, tmp_path):
    sweep = tmp_path / "runs"
    run = rolled_back(Path(shutil.copytree(small_run, sweep / "early", symlinks=True)))
    shutil.rmtree(run / "checkpoints")
    saved = save(sweep, tmp_path / "kept")
    assert saved.returncode == 0 and "left out early" in saved.stdout
    assert not (tmp_path / "kept" / "early").exists()


def test_the_committed_ledgers_load_with_their_totals():
    """docs/results' carry ledgers, written before the ledger moved to runs/, read as they are."""
    ledgers = sorted(
        (Path(__file__).resolve().parents[1] / "docs/results").glob("carry-ledger*.json")
    )
    assert ledgers
    for path in ledgers:
        data = json.loads(path.read_text())
        ledger = Ledger.read(path, data["cap_bytes"] / 1e6)
        assert ledger.entries == data["carries"] and ledger.total == data["total_bytes"] > 0
        assert ledger.cap_bytes == data["cap_bytes"]
