"""study/rerun_check.py: a rerun is identical to its original in every column but the wall clock."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "study/rerun_check.py"


def run_folder(root: Path, returns: list[float], clock: float) -> Path:
    root.mkdir()
    episodes = ["step,episode,return,length,time_s"]
    episodes += [f"{100 * i},{i},{r!r},100,{clock * i}" for i, r in enumerate(returns, 1)]
    (root / "episodes.csv").write_text("\n".join(episodes) + "\n")
    evals = ["step,mean_return,std_return,episodes,time_s"]
    evals += [f"{100 * i},{r!r},0.0,5,{clock * i}" for i, r in enumerate(returns[::2], 1)]
    (root / "evals.csv").write_text("\n".join(evals) + "\n")
    return root


def check(a: Path, b: Path, out: Path) -> tuple[int, str, dict]:
    made = subprocess.run(
        [sys.executable, str(SCRIPT), str(a), str(b), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    return made.returncode, made.stdout, json.loads(out.read_text())


def test_only_the_wall_clock_may_differ(tmp_path):
    returns = [-100.5, 20.25, 0.1 + 0.2, 250.0]
    original = run_folder(tmp_path / "a", returns, clock=1.0)
    same = run_folder(tmp_path / "b", returns, clock=2.5)  # another machine's clock
    code, out, found = check(original, same, tmp_path / "same.json")
    assert code == 0 and found["episodes.csv"]["identical"] and found["evals.csv"]["identical"]
    assert "episodes.csv: identical in every column but the wall clock (4 rows)" in out

    parted = run_folder(
        tmp_path / "c", [-100.5, 20.25, 0.30000000000000004 + 1e-16, 250.0], clock=1.0
    )
    code, out, found = check(original, parted, tmp_path / "parted.json")
    assert (
        code == 1
        and found["episodes.csv"]["step"] == 300
        and found["episodes.csv"]["columns"] == ["return"]
    )
    assert found["evals.csv"]["step"] == 200  # its second row holds the third episode's return


def test_a_shorter_rerun_is_equal_as_far_as_it_goes_but_not_identical(tmp_path):
    original = run_folder(tmp_path / "a", [1.0, 2.0, 3.0, 4.0], clock=1.0)
    shorter = run_folder(tmp_path / "b", [1.0, 2.0], clock=1.0)
    code, out, found = check(original, shorter, tmp_path / "short.json")
    assert (
        code == 1
        and found["episodes.csv"]["rows"] == [4, 2]
        and found["episodes.csv"]["first_row"] == 2
    )
    assert "equal as far as both go, 4 against 2 rows" in out
