"""The study as chapters (sweep/presets.py) and the estimate a dry run prints (sweep/estimate.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import redq

from redq_cli.algo.config import RunConfig
from redq_cli.algo.cost import rate_key
from redq_cli.runs.folders import default_run_name
from redq_cli.sweep.command import preset_configs
from redq_cli.sweep.estimate import RATES_FILE, cpu_name, estimate_sweep
from redq_cli.sweep.grid import chapter_of, entry_config
from redq_cli.sweep.planning import PlannedRun
from redq_cli.sweep.presets import BIPEDAL_CHAPTERS, LUNAR_CHAPTERS, PresetRun


def names(configs: list[RunConfig]) -> list[str]:
    return [default_run_name(c) for c in configs]


def test_the_chapters_make_up_the_study_each_run_once():
    study = names(preset_configs("study", ["lunar"], None, {}))
    parts = [
        names(preset_configs("study", ["lunar"], None, {}, chapter=c.name)) for c in LUNAR_CHAPTERS
    ]
    assert sorted(study) == sorted(n for part in parts for n in part)
    # the 20 runs of the study before chapters, CrossQ 256-wide x2, and the decisive study's new seeds:
    # SAC s4-s9 at both alphas, CrossQ-256 s2-s11, REDQ N5 G5 s2-s9 at both alphas
    assert len(set(study)) == len(study) == 22 + 12 + 10 + 16
    sac = names(preset_configs("study", ["lunar"], None, {}, chapter="table1-sac"))
    assert sac == [f"SAC_alpha{a}-LunarLander-s{s}" for a in ("0.05", "0.2") for s in range(4)]
    ten = names(preset_configs("study", ["lunar"], None, {}, chapter="ten-sac"))
    assert ten == [f"SAC_alpha{a}-LunarLander-s{s}" for s in range(4, 10) for a in ("0.05", "0.2")]
    crossq = names(preset_configs("study", ["lunar"], None, {}, chapter="ten-crossq256"))
    assert crossq == [f"CROSSQ_alphaauto_critic256x256-LunarLander-s{s}" for s in range(2, 12)]
    redq = names(preset_configs("study", ["lunar"], None, {}, chapter="ten-redq"))
    assert redq == [
        f"REDQ_alpha{a}_N5_G5_M2-LunarLander-s{s}" for s in range(2, 10) for a in ("0.05", "0.2")
    ]


def test_the_bipedal_study_has_its_own_budgets():
    configs = preset_configs("study", ["bipedal"], None, {})
    budgets = {(c.experiment_id, c.seed): c.steps for c in configs}
    assert budgets == {
        ("SAC_alpha0.05", 0): 300_000,
        ("SAC_alpha0.05", 1): 300_000,
        ("SAC_alpha0.2", 0): 300_000,
        ("SAC_alpha0.2", 1): 300_000,
        ("REDQ_alpha0.05_N5_G5_M2", 0): 200_000,
        ("REDQ_alpha0.05_N5_G5_M2", 1): 200_000,
    }
    assert [c.name for c in BIPEDAL_CHAPTERS] == ["sac-0.05", "sac-0.2", "redq"]


def test_each_run_knows_its_chapter():
    for chapter in LUNAR_CHAPTERS + BIPEDAL_CHAPTERS:
        env = "lunar" if chapter in LUNAR_CHAPTERS else "bipedal"
        for cfg in preset_configs("study", [env], None, {}, chapter=chapter.name):
            assert chapter_of(cfg) == chapter.name
    outside = preset_configs("table1", ["lunar"], None, {})[
        -1
    ]  # REDQ N10 G20 at 200k: same fields as the study's
    assert (
        chapter_of(outside) == "table1-n10"
    )  # the chapter is a matter of the algorithm fields, not the budget


def test_a_configuration_may_fix_its_kernels_which_the_command_line_replaces():
    fixed = PresetRun("droq", None, seeds=2, steps=60_000, kernels="compiled")
    cfg = entry_config(fixed, "lunar", 1, fixed.steps, {})
    assert cfg.kernels == "compiled" and cfg.dropout > 0 and cfg.steps == 60_000
    assert (
        entry_config(fixed, "lunar", 1, fixed.steps, {"kernels": "autograd"}).kernels == "autograd"
    )
    plain = entry_config(PresetRun("droq", None, seeds=2, steps=60_000), "lunar", 1, 60_000, {})
    assert plain.kernels == "auto"
    assert rate_key(cfg, 1) != rate_key(
        plain, 1
    )  # timed under its own key: another implementation's cost
    # the chapter is the algorithm's: a record of either implementation belongs to the one chapter
    assert chapter_of(cfg) == chapter_of(plain) == "droq"
    narrow = PresetRun(
        "crossq", None, seeds=2, steps=60_000, critic_hidden=(256, 256)
    )  # the same for widths
    assert entry_config(
        narrow, "lunar", 0, 60_000, {"critic_hidden": (128, 128)}
    ).critic_hidden == (128, 128)


def test_chapter_refusals(tmp_path):
    code, _, err = redq("sweep", "study", "--chapter", "nope", "--runs-dir", tmp_path, "--dry-run")
    assert code == 2 and "no chapter 'nope'" in err and "table1-sac" in err
    code, _, err = redq(
        "sweep", "table1", "--chapter", "table1-sac", "--runs-dir", tmp_path, "--dry-run"
    )
    assert code == 2 and "--chapter is for the study" in err
    code, _, err = redq(
        "sweep", "study", "--env", "Pendulum-v1", "--runs-dir", tmp_path, "--dry-run"
    )
    assert code == 2 and "no chapters for Pendulum-v1" in err


def fake_rates(sweep: Path, configs: list[RunConfig], threads: int, rate: float) -> None:
    sweep.mkdir(parents=True, exist_ok=True)
    (sweep / RATES_FILE).write_text(
        json.dumps(
            {
                "cpu": cpu_name(),
                "rates": {rate_key(c, threads): {"env_steps_per_s": rate} for c in configs},
            }
        )
    )


def test_dry_run_prints_each_runs_hours_and_the_totals_from_cached_rates(tmp_path):
    configs = preset_configs("study", ["lunar"], None, {}, chapter="table1-sac")
    fake_rates(
        tmp_path / "study-LunarLander", configs, 1, 95.0
    )  # (100000 - 5000) / 95 = 1000 s per run
    code, out, err = redq(
        "sweep",
        "study",
        "--chapter",
        "table1-sac",
        "--runs-dir",
        tmp_path,
        "--workers",
        "2",
        "--threads",
        "1",
        "--dry-run",
    )
    assert code == 0, err
    assert out.count("~0.28 h at 95.0 steps/s") == 8 and "chapter table1-sac" in out
    assert "2 worker(s) x 1 thread(s): 2.2 core-hours, 1.1 h wall-clock for 8 run(s)" in out
    assert "0 rate(s) timed now" in out and "timing" not in err


def test_estimate_measures_each_distinct_configuration_once_and_caches_it(tmp_path):
    # CrossQ with 1024- and 256-wide critics, two seeds each: two costs; REDQ at two fixed alphas: one cost
    configs = preset_configs("study", ["lunar"], None, {}, chapter="crossq")
    plan = [PlannedRun(default_run_name(c), c, "start") for c in configs]
    timed = []

    def measure(cfg: RunConfig, threads: int) -> float:
        timed.append(cfg.experiment_id)
        return 10.0 if cfg.critic_hidden == (1024, 1024) else 20.0

    say = lambda text: None  # noqa: E731
    est = estimate_sweep(
        tmp_path, plan, workers=1, threads=1, cores=2, measure=measure, say=say, cpu="Test CPU"
    )
    assert len(timed) == 2 and len(set(timed)) == 2
    train = 60_000 - configs[0].start_steps
    assert est.core_hours == pytest.approx(2 * train / 10 / 3600 + 2 * train / 20 / 3600)
    assert est.wall_hours == pytest.approx(est.core_hours)  # one worker
    again = estimate_sweep(
        tmp_path, plan, workers=2, threads=1, cores=2, measure=measure, say=say, cpu="Test CPU"
    )
    assert len(timed) == 2 and again.measured == 0
    # list scheduling: the two slow runs first, one on each worker, then the two fast ones after them
    assert again.wall_hours == pytest.approx(train / 10 / 3600 + train / 20 / 3600)
    assert (
        estimate_sweep(tmp_path, plan, 1, 1, 2, measure, say, "Another CPU").measured == 2
    )  # measured anew
    resumed = [PlannedRun(plan[0].name, plan[0].config, "resume", 50_000)]
    assert estimate_sweep(
        tmp_path, resumed, 1, 1, 2, measure, say, "Another CPU"
    ).core_hours == pytest.approx(10_000 / 10 / 3600)
    redq_chapter = preset_configs("study", ["lunar"], None, {}, chapter="table1-redq")
    assert (
        len({rate_key(c, 1) for c in redq_chapter}) == 1
    )  # alpha's value does not change the cost


def test_oversubscribed_cores_slow_the_estimate(tmp_path):
    cfg = preset_configs("study", ["lunar"], None, {}, chapter="table1-sac")[0]
    plan = [PlannedRun(default_run_name(cfg), cfg, "start")]
    fit = estimate_sweep(tmp_path, plan, 2, 1, 2, lambda c, t: 100.0, lambda t: None, "X")
    over = estimate_sweep(tmp_path, plan, 4, 1, 2, lambda c, t: 100.0, lambda t: None, "X")
    assert over.runs[plan[0].name].hours == pytest.approx(2 * fit.runs[plan[0].name].hours)


@pytest.mark.slow  # a real probe of a tiny config: a few seconds
def test_a_real_probe_gives_a_positive_rate(tmp_path):
    from redq_cli.algo.options_to_config import config_from_options
    from redq_cli.sweep.estimate import measure_rate

    cfg = config_from_options(
        "Pendulum-v1",
        "sac",
        steps=1000,
        start_steps=256,
        batch_size=64,
        policy_hidden=(32, 32),
        critic_hidden=(32, 32),
    )
    assert measure_rate(cfg, 1) > 1.0


def study_rate_file(path: Path, seconds: dict[str, float], default: float) -> None:
    """A rate file (bench/study_rates.py's form) with a rate for every configuration of the LunarLander study:
    `seconds` by experiment id, the others `default`."""
    keys = {c.experiment_id: rate_key(c, 1) for c in preset_configs("study", ["lunar"], None, {})}
    path.write_text(
        json.dumps(
            {
                "settings": {"cpu": "Test CPU", "threads": 1},
                "machine": {"measured_at": "2026-12-17T00:00:00Z"},
                "seconds_per_step": {e: seconds.get(e, default) for e in keys},
                "rate_keys": keys,
            }
        )
    )


def test_chapters_count_the_core_hours_left_from_each_carried_step(tmp_path):
    configs = preset_configs("study", ["lunar"], None, {}, chapter="crossq")
    wide = [c for c in configs if c.critic_hidden != (256, 256)]
    narrow = [c for c in configs if c.critic_hidden == (256, 256)]
    study_rate_file(
        tmp_path / "rates.json", {wide[0].experiment_id: 0.2, narrow[0].experiment_id: 0.02}, 0.01
    )
    records = tmp_path / "runs"
    finished, carried = default_run_name(narrow[0]), default_run_name(wide[0])
    for name, state, step in ((finished, "finished", 60_000), (carried, "interrupted", 35_000)):
        (records / name / "checkpoints").mkdir(parents=True)
        (records / name / "status.json").write_text(
            json.dumps(
                {
                    "state": state,
                    "step": step,
                    "sessions": [{"machine": {"cpu": "Test CPU"}, "commit": "abcdef0123"}],
                }
            )
        )
        for other in (
            "config.json",
            "episodes.csv",
            "evals.csv",
        ):  # a complete record (record_folder.py)
            (records / name / other).write_text("")
    (records / carried / "checkpoints" / "latest").write_text("step_35000.pt")
    code, out, err = redq(
        "records", "chapters", records, "--env", "lunar", "--rates", tmp_path / "rates.json"
    )
    assert code == 0, err
    chapters = json.loads(out)
    crossq = next(c for c in chapters if c["chapter"] == "crossq")
    warm_up = wide[0].start_steps
    expected = (
        (60_000 - 35_000) * 0.2 + (60_000 - warm_up) * 0.2 + (60_000 - warm_up) * 0.02
    ) / 3600
    assert crossq["left_core_hours"] == pytest.approx(expected)
    assert crossq["finished"] == [finished] and crossq["carried"] == {carried: 35_000}
    code, out, err = redq(
        "records",
        "chapters",
        records,
        "--env",
        "lunar",
        "--rates",
        tmp_path / "rates.json",
        "--markdown",
    )
    assert code == 0, err
    assert f"| 1/4 | {carried} (35,000) | Test CPU | abcdef0 | {expected:.1f} |" in out
    sac = preset_configs("study", ["lunar"], None, {}, chapter="table1-sac")[0]
    assert next(c for c in chapters if c["chapter"] == "table1-sac")[
        "left_core_hours"
    ] == pytest.approx(8 * (sac.steps - sac.start_steps) * 0.01 / 3600)  # not begun: all of it
    total = sum(c["left_core_hours"] for c in chapters)
    assert (
        f"In all: 1 of 60 runs finished, 1 carried; {total:.1f} core-hours left at the Test CPU rates"
        in out
    )


def test_chapters_refuse_a_rate_file_without_a_chapters_configuration(tmp_path):
    cfg = preset_configs("study", ["lunar"], None, {}, chapter="table1-sac")[0]
    rates = {
        "settings": {"cpu": "Test CPU", "threads": 1},
        "machine": {"measured_at": "2026-12-17T00:00:00Z"},
        "seconds_per_step": {"SAC_alpha0.05": 0.01},
        "rate_keys": {"SAC_alpha0.05": rate_key(cfg, 1)},
    }
    (tmp_path / "rates.json").write_text(json.dumps(rates))
    (tmp_path / "runs").mkdir()
    code, _, err = redq(
        "records",
        "chapters",
        tmp_path / "runs",
        "--env",
        "lunar",
        "--rates",
        tmp_path / "rates.json",
    )
    assert (
        code == 2
        and "has no rate for REDQ_alpha0.05_N5_G5_M2-LunarLander-s0" in err
        and len(err.splitlines()) == 1
    )
