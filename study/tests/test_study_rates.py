"""study/rates.py, which makes the study's rate files: each configuration of the study's plan timed
once, and each record's predicted hours against its measured ones."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

from redq_cli.algo.cost import rate_key
from redq_cli.analysis.rate_clock import RateClock

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("study_rates", ROOT / "study" / "rates.py")
study_rates = importlib.util.module_from_spec(spec)
spec.loader.exec_module(study_rates)


def test_rates_predict_each_records_hours_and_its_error_on_the_same_cpu(tmp_path):
    """study/rates.py: predicted hours = steps after the warm-up / rate; the error only on one
    CPU."""
    configs = study_rates.distinct_configs("lunar", 1)
    assert (
        "SAC_alpha0.05" in configs and "SAC_alpha0.2" not in configs
    )  # alpha's value does not change the cost
    records = tmp_path / "runs"
    for seed, cpu in (
        (0, "AMD EPYC"),
        (1, "CPU B"),
    ):  # two committed records, the second said to be elsewhere
        run = shutil.copytree(
            ROOT / "docs/results/lunar/runs" / f"SAC_alpha0.2-LunarLander-s{seed}",
            records / f"SAC_alpha0.2-LunarLander-s{seed}",
        )
        status = json.loads((run / "status.json").read_text())
        for session in status["sessions"]:
            session["machine"]["cpu"] = cpu
        status["train_time_s"] = 2000.0
        (run / "status.json").write_text(json.dumps(status))
    rate_file = tmp_path / "rates.json"
    rate_file.write_text(
        json.dumps(
            {
                "machine": {"measured_at": "2026-12-17T00:00:00Z"},
                "settings": {"cpu": "AMD EPYC", "threads": 1},
                "seconds_per_step": {"SAC_alpha0.05": 1 / 95},
                "rate_keys": {"SAC_alpha0.05": rate_key(configs["SAC_alpha0.05"], 1)},
            }
        )
    )
    rows = study_rates.predictions(
        records, RateClock.load(rate_file)
    )  # (100000 - 5000) / 95 = 1000 s predicted, 2000 s measured
    assert [(r["run"], round(r["predicted_hours"] * 3600, 6), r["error"]) for r in rows] == [
        ("SAC_alpha0.2-LunarLander-s0", 1000.0, -0.5),
        ("SAC_alpha0.2-LunarLander-s1", 1000.0, None),
    ]
