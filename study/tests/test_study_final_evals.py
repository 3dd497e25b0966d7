"""study/final_evals.py: the records' final evaluations are committed data, scored once per
policy."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RECORD = ROOT / "docs/results/lunar/runs/SAC_alpha0.2-LunarLander-s0"
SCRIPT = ROOT / "study/final_evals.py"


def final_evals(results: Path, *args: str) -> subprocess.CompletedProcess:
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])  # redq
    return subprocess.run(  # on a results folder of copied records
        [sys.executable, str(SCRIPT), "lunar", "--results", str(results), *args],
        capture_output=True,
        text=True,
        env={**os.environ, "PATH": path},
        timeout=600,
    )


def test_a_record_is_scored_once_per_policy_and_the_record_is_only_read(tmp_path):
    results = tmp_path / "results"
    (results / "lunar" / "runs").mkdir(parents=True)
    record = shutil.copytree(RECORD, results / "lunar" / "runs" / RECORD.name)
    before = sorted(p.name for p in record.iterdir())

    unscored = final_evals(results, "--episodes", "2", "--check")
    assert unscored.returncode == 1 and RECORD.name in unscored.stderr

    scored = final_evals(results, "--episodes", "2")
    assert scored.returncode == 0, scored.stderr
    kept = json.loads((results / "lunar" / "final-evals.json").read_text())
    entry = kept[RECORD.name]
    policy = json.loads((RECORD / "policy.json").read_text())
    assert entry["policy"] == {"step": policy["step"], "sha256": policy["sha256"]}
    assert entry["episodes"] == 2 and len(entry["returns"]) == len(entry["lengths"]) == 2
    assert abs(sum(entry["returns"]) / 2 - entry["mean_return"]) < 1e-9
    assert sorted(p.name for p in record.iterdir()) == before  # nothing written into the record

    again = final_evals(results, "--episodes", "2")
    assert again.returncode == 0 and again.stdout == ""  # the same policy is not scored twice
    assert final_evals(results, "--episodes", "2", "--check").returncode == 0
    assert final_evals(results, "--episodes", "3", "--check").returncode == 1  # another protocol


def test_the_committed_evaluations_cover_every_finished_record_with_a_policy():
    """A remake reads the committed evaluations, so every published policy has its 100 episodes."""
    made = subprocess.run(
        [sys.executable, str(SCRIPT), "lunar", "--check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert made.returncode == 0, made.stderr
