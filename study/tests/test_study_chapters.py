"""The study's chapters (study/plans/*.toml): the runs each chapter holds, the study as a whole,
and a sweep folder that `redq sweep study --env lunar --chapter NAME` made before the plans,
resumed by `redq sweep --plan`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from redq_cli.runs.folders import default_run_name
from redq_cli.sweep.plan import load_plan, plan_configs
from testkit.cli_runner import redq

ROOT = Path(__file__).resolve().parents[2]
PLANS = ROOT / "study" / "plans"
# The manifest.json of the sweep that trained the ten-sac chapter (`redq sweep study --env lunar
# --chapter ten-sac --name ch9-lunar-ten-sac`, 2026-12-24), before the chapters became a plan.
OLD_MANIFEST = Path(__file__).parent / "fixtures" / "manifest-ch9-lunar-ten-sac.json"


def names(env: str, part=None) -> list[str]:
    return [
        default_run_name(c) for c in plan_configs(load_plan(PLANS / f"{env}.toml"), None, {}, part)
    ]


def test_the_chapters_make_up_the_study_each_run_once():
    plan = load_plan(PLANS / "lunar.toml")
    study = names("lunar")
    assert plan.name == "study-LunarLander"  # the folder `redq sweep study --env lunar` made
    assert sorted(study) == sorted(n for p in plan.parts for n in names("lunar", p.name))
    # the 20 runs of the study before chapters, CrossQ 256-wide x2, and the decisive study's new
    # seeds: SAC s4-s9 at both alphas, CrossQ-256 s2-s11, REDQ N5 G5 s2-s9 at both alphas
    assert len(set(study)) == len(study) == 22 + 12 + 10 + 16
    assert names("lunar", "table1-sac") == [
        f"SAC_alpha{a}-LunarLander-s{s}" for a in ("0.05", "0.2") for s in range(4)
    ]
    assert names("lunar", "ten-sac") == [
        f"SAC_alpha{a}-LunarLander-s{s}" for s in range(4, 10) for a in ("0.05", "0.2")
    ]
    assert names("lunar", "ten-crossq256") == [
        f"CROSSQ_alphaauto_critic256x256-LunarLander-s{s}" for s in range(2, 12)
    ]
    assert names("lunar", "ten-redq") == [
        f"REDQ_alpha{a}_N5_G5_M2-LunarLander-s{s}" for s in range(2, 10) for a in ("0.05", "0.2")
    ]
    droq = plan_configs(plan, None, {}, "droq")
    assert {c.kernels for c in droq} == {"sparse-dropout"} and {c.steps for c in droq} == {60_000}


def test_study_gives_each_configuration_its_seeds_and_budget():
    from redq_cli.algo.config import PRESETS as ALGORITHMS

    configs = plan_configs(load_plan(PLANS / "lunar.toml"), None, {})
    plan = {}
    for c in configs:
        plan.setdefault(c.experiment_id, set()).add((c.seed, c.steps))
    expected = {
        "SAC_alpha0.05": (10, 100_000),
        "SAC_alpha0.2": (10, 100_000),  # ten-sac adds s4-s9
        "REDQ_alpha0.05_N5_G5_M2": (10, 100_000),
        "REDQ_alpha0.2_N5_G5_M2": (10, 100_000),  # ten-redq
        "REDQ_alpha0.05_N10_G20_M2": (1, 60_000),
        "DROQ_alphaauto": (2, 60_000),
        "REDQ_alphaauto_N5_G5_M2": (3, 100_000),
    }
    for exp_id, (seeds, steps) in expected.items():
        assert plan.pop(exp_id) == {(s, steps) for s in range(seeds)}, exp_id
    assert {c.alpha for c in configs if c.algo == "droq"} == {None}  # learned
    # --steps replaces every budget (a quick trial of the whole study)
    assert {c.steps for c in plan_configs(load_plan(PLANS / "lunar.toml"), 2000, {})} == {2000}
    if "crossq" not in ALGORITHMS:
        assert plan == {}
        pytest.skip("crossq is not an algorithm of this version: its study runs are not checked")
    crossq = [c for c in configs if c.algo == "crossq"]
    assert {c.critic_hidden for c in crossq} == {
        (1024, 1024),
        (256, 256),
    }  # the preset's, and 256-wide
    assert plan.pop("CROSSQ_alphaauto") == {(0, 60_000), (1, 60_000)}
    # 256-wide: s0 and s1 at 60k, then ten-crossq256's s2-s11 at 100k
    assert plan == {
        "CROSSQ_alphaauto_critic256x256": {(0, 60_000), (1, 60_000)}
        | {(s, 100_000) for s in range(2, 12)}
    }
    assert {c.alpha for c in crossq} == {None}


def test_the_bipedal_study_has_its_own_budgets():
    plan = load_plan(PLANS / "bipedal.toml")
    budgets = {(c.experiment_id, c.seed): c.steps for c in plan_configs(plan, None, {})}
    assert budgets == {
        ("SAC_alpha0.05", 0): 300_000,
        ("SAC_alpha0.05", 1): 300_000,
        ("SAC_alpha0.2", 0): 300_000,
        ("SAC_alpha0.2", 1): 300_000,
        ("REDQ_alpha0.05_N5_G5_M2", 0): 200_000,
        ("REDQ_alpha0.05_N5_G5_M2", 1): 200_000,
    }
    assert [p.name for p in plan.parts] == ["sac-0.05", "sac-0.2", "redq"]
    assert plan.name == "study-BipedalWalker"


def test_a_chapters_old_sweep_folder_resumes_with_the_plan(tmp_path):
    """The runs of an old manifest are the plan's part, by name, id, seed and budget; with their run
    folders finished, the new command skips them all and keeps the manifest's rows and its start."""
    old = json.loads(OLD_MANIFEST.read_text())
    assert old["kind"] == "study" and old["grid"]["chapter"] == "ten-sac"
    plan = load_plan(PLANS / "lunar.toml")
    configs = plan_configs(plan, None, {}, "ten-sac")
    rows = [(r["name"], r["experiment_id"], r["seed"], r["steps"]) for r in old["runs"]]
    assert sorted(rows) == sorted(
        (default_run_name(c), c.experiment_id, c.seed, c.steps) for c in configs
    )
    sweep = tmp_path / old["name"]
    sweep.mkdir()
    shutil.copy(OLD_MANIFEST, sweep / "manifest.json")
    for cfg in configs:  # each run folder as a finished run leaves it (what planning reads)
        run = sweep / default_run_name(cfg)
        (run / "checkpoints").mkdir(parents=True)
        (run / "config.json").write_text(json.dumps(cfg.to_json()))
        (run / "status.json").write_text(json.dumps({"state": "finished", "step": cfg.steps}))
    command = ("sweep", "--plan", PLANS / "lunar.toml", "--part", "ten-sac", "--name", old["name"])
    code, out, err = redq(*command, "--runs-dir", tmp_path, "--dry-run", "--no-estimate")
    assert code == 0, err
    assert f"sweep {sweep}: 12 runs (12 skip)" in out and out.count("part ten-sac") == 12
    code, out, err = redq(*command, "--runs-dir", tmp_path, "--workers", "1")
    assert code == 0, err
    new = json.loads((sweep / "manifest.json").read_text())
    assert new["created_at"] == old["created_at"] and new["kind"] == "plan"
    assert new["grid"]["part"] == "ten-sac"
    assert [r["name"] for r in new["runs"]] == [default_run_name(c) for c in configs]
    assert {r["status"] for r in new["runs"]} == {"finished"}
