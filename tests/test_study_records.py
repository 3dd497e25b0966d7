"""docs/results/lunar-records.sh: a finished run's records carry the study across machines.

The study outlives a working session's machine; what it keeps of a finished run is its records
(config, status, CSVs). These tests check the script's two promises: `redq sweep` skips a run
restored from records, and `redq ls` / `redq plot` read the same numbers from it as from the run.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from conftest import redq
from redq_cli.algo.config import RunConfig
from redq_cli.runs.files import default_run_name
from redq_cli.sweep.planning import plan_sweep

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "results" / "lunar-records.sh"
RECORDS = ["config.json", "episodes.csv", "evals.csv", "status.json"]


def records(mode: str, sweep: Path, kept: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), mode, str(sweep), str(kept)], capture_output=True, text=True)


def run_config(run: Path) -> RunConfig:
    return RunConfig.from_json(json.loads((run / "config.json").read_text()))


def sweep_name(run: Path) -> str:
    """The folder name a sweep gives this run's configuration."""
    return default_run_name(run_config(run))


def a_sweep(small_run: Path, where: Path) -> Path:
    """A sweep folder with the finished small run, named as a sweep names it, and an interrupted copy."""
    sweep = where / "runs"
    shutil.copytree(small_run, sweep / sweep_name(small_run), symlinks=True)
    unfinished = sweep / "unfinished"
    shutil.copytree(small_run, unfinished, symlinks=True)
    status = json.loads((unfinished / "status.json").read_text())
    (unfinished / "status.json").write_text(json.dumps({**status, "state": "interrupted"}))
    return sweep


def test_save_keeps_only_finished_runs_and_only_their_records(small_run, tmp_path):
    sweep, kept = a_sweep(small_run, tmp_path), tmp_path / "kept"
    saved = records("save", sweep, kept)
    assert saved.returncode == 0, saved.stderr
    assert sorted(p.name for p in kept.iterdir()) == [sweep_name(small_run)]
    assert sorted(p.name for p in (kept / sweep_name(small_run)).iterdir()) == RECORDS
    for name in RECORDS:
        assert (kept / sweep_name(small_run) / name).read_bytes() == (small_run / name).read_bytes()


def test_a_restored_run_is_skipped_by_the_sweep_and_reads_the_same(small_run, tmp_path):
    kept, fresh = tmp_path / "kept", tmp_path / "fresh" / "sweep"
    assert records("save", a_sweep(small_run, tmp_path), kept).returncode == 0
    restored = records("restore", fresh, kept)
    assert restored.returncode == 0 and f"restored {sweep_name(small_run)}" in restored.stdout

    assert [p.action for p in plan_sweep(fresh, [run_config(small_run)])] == ["skip"]

    def listed(folder: Path) -> dict:
        ran = redq("ls", folder, "--json", check=True)
        row = json.loads(ran.stdout)[0]
        return {k: row[k] for k in ("experiment_id", "seed", "step", "last100", "best_eval", "train_hours")}

    assert listed(fresh) == listed(small_run.parent)


def test_nothing_is_overwritten(small_run, tmp_path):
    sweep, kept = a_sweep(small_run, tmp_path), tmp_path / "kept"
    assert records("save", sweep, kept).returncode == 0
    saved_csv = kept / sweep_name(small_run) / "episodes.csv"
    saved_csv.write_text(saved_csv.read_text() + "changed\n")
    again = records("save", sweep, kept)
    assert again.returncode == 1 and "nothing overwritten" in again.stderr
    assert saved_csv.read_text().endswith("changed\n")

    target = tmp_path / "fresh"
    (target / sweep_name(small_run)).mkdir(parents=True)
    restored = records("restore", target, kept)
    assert restored.returncode == 0 and "kept" in restored.stdout
    assert list((target / sweep_name(small_run)).iterdir()) == []


def test_bad_mode_and_missing_folders_exit_2(tmp_path):
    assert records("copy", tmp_path, tmp_path).returncode == 2
    assert records("save", tmp_path / "none", tmp_path).returncode == 2
    assert records("restore", tmp_path, tmp_path / "none").returncode == 2
