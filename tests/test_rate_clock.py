"""`redq plot --rates`: the wall-clock findings on one machine's side-by-side rates, measured hours
kept beside."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import redq
from helpers import make_run

from redq_cli.algo.config import RunConfig
from redq_cli.algo.cost import rate_key

WARM_UP = 300
SECONDS = {"SAC_alpha0.05": 0.02, "REDQ_alpha0.05_N5_G5_M2": 0.1}


def study_run(
    root: Path, name: str, returns, cpu: str, algo: str = "sac", hours: float = 1.0
) -> Path:
    exp_id = "SAC_alpha0.05" if algo == "sac" else "REDQ_alpha0.05_N5_G5_M2"
    run = make_run(root, name, returns, algo=algo, exp_id=exp_id, hours=hours)
    config = json.loads((run / "config.json").read_text())
    config["start_steps"] = WARM_UP
    config.update(n_critics=5, utd=5, m_subset=2) if algo == "redq" else config.update(
        n_critics=2, utd=1, m_subset=2
    )
    (run / "config.json").write_text(json.dumps(config))
    status = json.loads((run / "status.json").read_text())
    status["sessions"] = [{"machine": {"cpu": cpu, "threads": 1, "host": "vm"}}]
    (run / "status.json").write_text(json.dumps(status))
    return run


def rate_file(path: Path, runs: list[Path], cpu: str = "Test CPU", drop: str = "") -> Path:
    keys = {}
    for run in runs:
        cfg = RunConfig.from_json(json.loads((run / "config.json").read_text()))
        keys[json.loads((run / "config.json").read_text())["experiment_id"]] = rate_key(cfg, 1)
    doc = {
        "machine": {"cpu": cpu, "measured_at": "2026-12-17T12:00:00Z"},
        "settings": {"cpu": cpu, "threads": 1},
        "seconds_per_step": {k: v for k, v in SECONDS.items() if k != drop},
        "rate_keys": {k: v for k, v in keys.items() if k != drop},
    }
    path.write_text(json.dumps(doc))
    return path


def test_hours_come_from_the_rates_and_the_measured_ones_stay_beside(tmp_path):
    sweep = tmp_path / "sweep"
    i = np.arange(1, 21)  # 20 episodes of 100 steps: step 2000 at the end
    sac = study_run(sweep, "sac0", 15.0 * i, "Test CPU", hours=0.5)
    redq_run = study_run(sweep, "redq0", 15.0 * i, "Other CPU", algo="redq", hours=3.0)
    rates = rate_file(tmp_path / "rates.json", [sac, redq_run])
    out = redq(
        "plot",
        sweep,
        "--out",
        tmp_path / "f.png",
        "--smooth",
        "1",
        "--threshold",
        "150",
        "--json",
        "--rates",
        rates,
        check=True,
    )
    doc = json.loads(out.stdout)
    rows = {r["experiment_id"]: r for r in doc["configurations"]}
    # hand computation: (2000 steps - 300 warm-up) x seconds per step
    assert rows["SAC_alpha0.05"]["predicted_hours"] == pytest.approx([1700 * 0.02 / 3600])
    assert rows["REDQ_alpha0.05_N5_G5_M2"]["predicted_hours"] == pytest.approx([1700 * 0.1 / 3600])
    assert rows["SAC_alpha0.05"]["train_hours"] == pytest.approx(
        [0.5]
    )  # the measured hours are kept
    # return 150 first at episode 10, step 1000: (1000 - 300) steps on the clock
    reach = rows["REDQ_alpha0.05_N5_G5_M2"]["thresholds"][0]["per_run"][0]
    assert reach["step"] == 1000 and reach["hours"] == pytest.approx(700 * 0.1 / 3600)
    check = {r["run"]: r for r in doc["rates"]["hours_check"]}
    assert check["sac0"]["error"] == pytest.approx((1700 * 0.02 / 3600) / 0.5 - 1)
    assert check["redq0"]["error"] is None  # trained on another CPU: no error claimed
    assert doc["rates"]["cpu"] == "Test CPU"


def test_markdown_names_the_clock_and_lists_each_run(tmp_path):
    sweep = tmp_path / "sweep"
    sac = study_run(sweep, "sac0", 10.0 * np.arange(1, 11), "Test CPU", hours=0.5)
    rates = rate_file(tmp_path / "rates.json", [sac])
    out = redq(
        "plot", sweep, "--out", tmp_path / "f.png", "--markdown", "--rates", rates, check=True
    ).stdout
    table, check = out.split("\n\n")
    assert "train hours (measured)" in table and "train hours at the Test CPU rates" in table
    assert check.splitlines()[2].startswith("| sac0 | Test CPU | 0.50 | 0.00 |")
    without = redq("plot", sweep, "--out", tmp_path / "g.png", "--markdown", check=True).stdout
    assert "\n\n" not in without.strip() and "at the Test CPU rates" not in without


@pytest.mark.parametrize(
    "damage, fragment",
    [
        ("drop", "has no rate for redq0"),
        ("old", "rate_keys"),
        ("text", "not valid JSON"),
    ],
)
def test_a_rate_file_that_cannot_serve_is_one_line_exit_2(tmp_path, damage, fragment):
    sweep = tmp_path / "sweep"
    sac = study_run(sweep, "sac0", 10.0 * np.arange(1, 11), "Test CPU")
    redq_run = study_run(sweep, "redq0", 10.0 * np.arange(1, 11), "Test CPU", algo="redq")
    rates = rate_file(
        tmp_path / "rates.json",
        [sac, redq_run],
        drop="REDQ_alpha0.05_N5_G5_M2" if damage == "drop" else "",
    )
    if damage == "old":  # a rate file from before the keys were written
        doc = json.loads(rates.read_text())
        del doc["rate_keys"]
        rates.write_text(json.dumps(doc))
    if damage == "text":
        rates.write_text("{not json")
    proc = redq("plot", sweep, "--out", tmp_path / "f.png", "--rates", rates)
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "f.png").exists()
