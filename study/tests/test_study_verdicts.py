"""study/verdicts.py: the three-way verdicts' rule, on synthetic records whose answer is known."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("study_verdicts", ROOT / "study/verdicts.py")
verdicts = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = verdicts  # dataclasses look their module up
spec.loader.exec_module(verdicts)

CLAIM = verdicts.Claim("X learns faster than Y", "X_alpha0.2", "Y_alpha0.2", "auc")
RATES = {"seconds_per_step": {"X_alpha0.05": 0.1, "Y_alpha0.05": 0.01}}


def record(
    root: Path,
    experiment: str,
    seed: int,
    level: float,
    budget: int = 100_000,
    state: str = "finished",
) -> Path:
    """A record whose every 500-step episode returns `level`."""
    run = root / "runs" / f"{experiment}-LunarLander-s{seed}"
    run.mkdir(parents=True)
    (run / "status.json").write_text(json.dumps({"state": state, "steps": budget}))
    (run / "config.json").write_text(json.dumps({"experiment_id": experiment, "seed": seed}))
    rows = ["step,episode,return,length,time_s"]
    rows += [f"{500 * i},{i},{level},500,{i}" for i in range(1, budget // 500 + 1)]
    (run / "episodes.csv").write_text("\n".join(rows) + "\n")
    return run


def runs_of(root: Path) -> list:
    return [r for p in sorted((root / "runs").iterdir()) if (r := verdicts.read_run(p))]


def test_the_trailing_return_is_the_mean_of_the_last_100_episodes_by_that_step(tmp_path):
    run = record(tmp_path, "X_alpha0.2", 0, 0.0)
    rows = ["step,episode,return,length,time_s"] + [
        f"{10 * i},{i},{i},10,{i}" for i in range(1, 301)
    ]
    (run / "episodes.csv").write_text("\n".join(rows) + "\n")
    (read,) = runs_of(tmp_path)
    assert verdicts.trailing_return(read, 2000) == pytest.approx(np.mean(np.arange(101, 201)))
    assert verdicts.trailing_return(read, 2009) == pytest.approx(np.mean(np.arange(101, 201)))
    assert verdicts.trailing_return(read, 500) == pytest.approx(np.mean(np.arange(1, 51)))


@pytest.mark.parametrize(
    "x_level, y_level, expected", [(100.0, 0.0, "reproduced"), (0.0, 100.0, "contradicted")]
)
def test_separated_configurations_of_enough_runs_decide(tmp_path, x_level, y_level, expected):
    for seed in range(6):
        record(tmp_path, "X_alpha0.2", seed, x_level + seed)
        record(tmp_path, "Y_alpha0.2", seed, y_level + seed)
    verdict = verdicts.decide(CLAIM, runs_of(tmp_path), "lunar", {}, RATES)
    assert verdict["verdict"] == expected and verdict["to_decide"] is None
    assert verdict["tests"]["auc"]["p"] == (1.0 if expected == "reproduced" else 0.0)


def test_two_runs_that_beat_every_other_run_still_decide_nothing(tmp_path):
    for seed in range(2):
        record(tmp_path, "X_alpha0.2", seed, 100.0 + seed)
    for seed in range(8):
        record(tmp_path, "Y_alpha0.2", seed, float(seed))
    verdict = verdicts.decide(CLAIM, runs_of(tmp_path), "lunar", {}, RATES)
    assert verdict["tests"]["auc"]["lo"] == 1.0  # the bootstrap's degenerate interval
    assert verdict["verdict"] == "inconclusive"
    # at least 10 runs each: 8 more of X at 0.1 s a step, 2 more of Y at 0.01 s, 100k steps each
    assert verdict["to_decide"]["new_runs"] == {"X_alpha0.2": 8, "Y_alpha0.2": 2}
    assert verdict["to_decide"]["core_hours"] == pytest.approx(
        round((8 * 0.1 + 2 * 0.01) * 1e5 / 3600, 1)
    )


def test_runs_of_another_budget_and_carried_runs_are_left_out(tmp_path):
    for seed in range(5):
        record(tmp_path, "X_alpha0.2", seed, 100.0 + seed)
        record(tmp_path, "Y_alpha0.2", seed, float(seed))
    record(tmp_path, "X_alpha0.2", 7, -500.0, budget=60_000)  # another budget: would spoil the test
    record(tmp_path, "Y_alpha0.2", 8, 900.0, state="running")  # carried: not finished
    verdict = verdicts.decide(CLAIM, runs_of(tmp_path), "lunar", {}, RATES)
    assert verdict["verdict"] == "reproduced" and verdict["left_out_other_budget"] == 1
    assert len(verdict["x_runs"]) == len(verdict["y_runs"]) == 5


def test_the_final_evaluations_are_read_from_the_committed_file(tmp_path):
    for seed in range(5):
        record(tmp_path, "X_alpha0.2", seed, 1.0)
        record(tmp_path, "Y_alpha0.2", seed, 1.0)
    evals = {f"X_alpha0.2-LunarLander-s{s}": {"mean_return": 200.0 + s} for s in range(5)}
    evals |= {f"Y_alpha0.2-LunarLander-s{s}": {"mean_return": 100.0 + s} for s in range(5)}
    verdict = verdicts.decide(CLAIM, runs_of(tmp_path), "lunar", evals, RATES)
    assert verdict["tests"]["final eval"]["p"] == 1.0
    assert verdict["tests"]["auc"]["p"] == 0.5 and verdict["verdict"] == "inconclusive"
