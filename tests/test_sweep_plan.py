"""Sweep plans (sweep/plan.py: `redq sweep --plan FILE [--part NAME]`), where a plan stands
(`redq records progress`, sweep/plan_progress.py) and the estimate a dry run prints
(sweep/estimate.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import redq

from redq_cli.algo.config import RunConfig
from redq_cli.algo.cost import rate_key
from redq_cli.errors import ConfigError
from redq_cli.runs.folders import default_run_name
from redq_cli.sweep.estimate import RATES_FILE, cpu_name, estimate_sweep
from redq_cli.sweep.plan import load_plan, part_configs, plan_configs
from redq_cli.sweep.planning import PlannedRun

# A plan of the form a user writes for a study of their own: two parts, defaults at both levels.
PLAN = """\
name = "my-study"

[defaults]
env = "lunar"
steps = 100_000

[[parts]]
name = "sac"
about = "SAC at both alphas"
defaults = { algo = "sac" }
runs = [{ alpha = 0.05, seeds = "0-3" }, { alpha = 0.2, seeds = [0, 1, 2, 3] }]

[[parts]]
name = "crossq"
about = "CrossQ with 1024- and 256-wide critics"
runs = [
    { algo = "crossq", steps = 60_000, seeds = "0-1" },
    { algo = "crossq", critic-hidden = [256, 256], steps = 60_000, seeds = "0-1" },
]

[[parts]]
name = "redq"
about = "REDQ N5 G5 at both alphas, alternating by seed"
defaults = { algo = "redq", n_critics = 5, utd = 5, m_subset = 2 }
runs = [
    { alpha = 0.05, seeds = [0] },
    { alpha = 0.2, seeds = [0] },
    { alpha = 0.05, seeds = [1] },
    { alpha = 0.2, seeds = [1] },
]
"""


@pytest.fixture
def plan_file(tmp_path: Path) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(PLAN)
    return path


def names(configs: list[RunConfig]) -> list[str]:
    return [default_run_name(c) for c in configs]


def test_a_plan_gives_each_part_its_runs_in_order_over_its_defaults(plan_file):
    plan = load_plan(plan_file)
    assert [p.name for p in plan.parts] == ["sac", "crossq", "redq"]
    sac = plan_configs(plan, None, {}, "sac")
    assert names(sac) == [
        f"SAC_alpha{a}-LunarLander-s{s}" for a in ("0.05", "0.2") for s in range(4)
    ]
    assert {c.steps for c in sac} == {100_000}
    crossq = plan_configs(plan, None, {}, "crossq")
    assert [c.critic_hidden for c in crossq] == [(1024, 1024)] * 2 + [(256, 256)] * 2
    assert {c.steps for c in crossq} == {60_000}  # a run's own budget wins over the defaults
    redq_part = names(plan_configs(plan, None, {}, "redq"))
    assert redq_part == [
        f"REDQ_alpha{a}_N5_G5_M2-LunarLander-s{s}" for s in range(2) for a in ("0.05", "0.2")
    ]
    everything = plan_configs(plan, None, {})
    assert names(everything) == names(sac) + names(crossq) + redq_part
    # --steps replaces every budget; a train option passed through replaces a run's setting
    assert {c.steps for c in plan_configs(plan, 2000, {})} == {2000}
    narrow = plan_configs(plan, None, {"critic_hidden": (128, 128)}, "crossq")
    assert {c.critic_hidden for c in narrow} == {(128, 128)}
    assert {part for part, _ in part_configs(plan, None, {})} == {"sac", "crossq", "redq"}


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("", "has no runs"),
        ("parts = [{ name = 'a', runs = [{ algo = 'sac' }] }]", "has no seeds"),
        ("parts = [{ name = 'a', runs = [{ algo = 'sac', seeds = 3 }] }]", "seeds must be a list"),
        ("parts = [{ name = 'a', runs = [{ algo = 'sac', seeds = '3-1' }] }]", "ends before"),
        ("parts = [{ name = 'a', runs = [{ colour = 'red', seeds = '0' }] }]", "colour is no"),
        ("parts = [{ name = 'a', runs = [{ seed = 1, seeds = '0' }] }]", "seed is no"),
        ("parts = [{ name = 'a', runs = [{ seeds = '0' }] }, { name = 'a' }]", "a name of its own"),
        ("parts = [{ name = 'a', colour = 1 }]", "unknown keys colour"),
        ("title = 'x'", "unknown keys title"),
        ("parts = [", "is not valid TOML"),
    ],
)
def test_a_bad_plan_is_one_line_before_anything_starts(tmp_path, text, fragment):
    (tmp_path / "bad.toml").write_text(text)
    code, _, err = redq(
        "sweep", "--plan", tmp_path / "bad.toml", "--runs-dir", tmp_path, "--dry-run"
    )
    assert code == 2 and fragment in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "bad-LunarLander").exists()


def test_plan_refusals(plan_file, tmp_path):
    def refused(*args: str) -> str:
        code, _, err = redq("sweep", *args, "--runs-dir", tmp_path, "--dry-run")
        assert code == 2, err
        return err

    assert "no part 'nope'" in refused("--plan", plan_file, "--part", "nope")
    assert "parts: sac, crossq, redq" in refused("--plan", plan_file, "--part", "nope")
    assert "--part is for a plan file" in refused("table1", "--part", "sac")
    assert "drop the preset 'table1'" in refused("table1", "--plan", plan_file)
    assert "drop --seeds" in refused("--plan", plan_file, "--seeds", "0-2")
    assert "does not exist" in refused("--plan", tmp_path / "none.toml")
    assert "is a folder" in refused("--plan", tmp_path)
    with pytest.raises(ConfigError, match="invalid, nothing was started"):
        plan_configs(load_plan(plan_file), None, {"m_subset": 9}, "redq")  # M > N


def test_the_plan_names_its_sweep_folder_and_a_plan_without_a_name_its_file(plan_file, tmp_path):
    code, out, err = redq(
        "sweep", "--plan", plan_file, "--runs-dir", tmp_path, "--dry-run", "--no-estimate"
    )
    assert code == 0, err
    assert f"sweep {tmp_path / 'my-study'}: 16 runs (16 start)" in out
    assert out.count("  part sac") == 8 and out.count("  part redq") == 4
    unnamed = tmp_path / "mine.toml"
    unnamed.write_text(PLAN.replace('name = "my-study"\n', ""))
    code, out, _ = redq(
        "sweep", "--plan", unnamed, "--part", "redq", "--runs-dir", tmp_path, "--dry-run",
        "--no-estimate",
    )  # fmt: skip
    assert code == 0 and f"sweep {tmp_path / 'mine-LunarLander'}: 4 runs" in out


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


def test_dry_run_prints_each_runs_hours_and_the_totals_from_cached_rates(plan_file, tmp_path):
    configs = plan_configs(load_plan(plan_file), None, {}, "sac")
    fake_rates(tmp_path / "my-study", configs, 1, 95.0)  # (100000 - 5000) / 95 = 1000 s per run
    code, out, err = redq(
        "sweep", "--plan", plan_file, "--part", "sac", "--runs-dir", tmp_path,
        "--workers", "2", "--threads", "1", "--dry-run",
    )  # fmt: skip
    assert code == 0, err
    assert out.count("~0.28 h at 95.0 steps/s") == 8 and "part sac" in out
    assert "2 worker(s) x 1 thread(s): 2.2 core-hours, 1.1 h wall-clock for 8 run(s)" in out
    assert "0 rate(s) timed now" in out and "timing" not in err


def test_estimate_measures_each_distinct_configuration_once_and_caches_it(plan_file, tmp_path):
    # CrossQ with 1024- and 256-wide critics, two seeds each: two costs; REDQ at two alphas: one
    configs = plan_configs(load_plan(plan_file), None, {}, "crossq")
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
    # list scheduling: the two slow runs first, one on each worker, then the two fast ones
    assert again.wall_hours == pytest.approx(train / 10 / 3600 + train / 20 / 3600)
    assert (
        estimate_sweep(tmp_path, plan, 1, 1, 2, measure, say, "Another CPU").measured == 2
    )  # measured anew
    resumed = [PlannedRun(plan[0].name, plan[0].config, "resume", 50_000)]
    assert estimate_sweep(
        tmp_path, resumed, 1, 1, 2, measure, say, "Another CPU"
    ).core_hours == pytest.approx(10_000 / 10 / 3600)
    redq_part = plan_configs(load_plan(plan_file), None, {}, "redq")
    assert len({rate_key(c, 1) for c in redq_part}) == 1  # alpha's value does not change the cost


def test_oversubscribed_cores_slow_the_estimate(plan_file, tmp_path):
    cfg = plan_configs(load_plan(plan_file), None, {}, "sac")[0]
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


def rate_file(path: Path, configs: list[RunConfig], seconds: dict[str, float], default: float):
    """A rate file (as `redq plot --rates` reads it) with a rate for each of `configs`: `seconds` by
    experiment id, the others `default`."""
    keys = {c.experiment_id: rate_key(c, 1) for c in configs}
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


def test_progress_counts_the_core_hours_left_from_each_carried_step(plan_file, tmp_path):
    plan = load_plan(plan_file)
    configs = plan_configs(plan, None, {}, "crossq")
    wide = [c for c in configs if c.critic_hidden != (256, 256)]
    narrow = [c for c in configs if c.critic_hidden == (256, 256)]
    rates = {wide[0].experiment_id: 0.2, narrow[0].experiment_id: 0.02}
    rate_file(tmp_path / "rates.json", plan_configs(plan, None, {}), rates, 0.01)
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
        for other in ("config.json", "episodes.csv", "evals.csv"):  # a complete record
            (records / name / other).write_text("")
    (records / carried / "checkpoints" / "latest").write_text("step_35000.pt")
    progress = ("records", "progress", records, "--plan", plan_file)
    code, out, err = redq(*progress, "--rates", tmp_path / "rates.json")
    assert code == 0, err
    parts = json.loads(out)
    crossq = next(p for p in parts if p["part"] == "crossq")
    assert crossq["about"] == "CrossQ with 1024- and 256-wide critics"
    warm_up = wide[0].start_steps
    expected = (
        (60_000 - 35_000) * 0.2 + (60_000 - warm_up) * 0.2 + (60_000 - warm_up) * 0.02
    ) / 3600
    assert crossq["left_core_hours"] == pytest.approx(expected)
    assert crossq["finished"] == [finished] and crossq["carried"] == {carried: 35_000}
    code, out, err = redq(*progress, "--rates", tmp_path / "rates.json", "--markdown")
    assert code == 0, err
    assert out.startswith("| part | about | runs finished |")
    assert f"| 1/4 | {carried} (35,000) | Test CPU | abcdef0 | {expected:.1f} |" in out
    sac = plan_configs(plan, None, {}, "sac")[0]
    assert next(p for p in parts if p["part"] == "sac")["left_core_hours"] == pytest.approx(
        8 * (sac.steps - sac.start_steps) * 0.01 / 3600
    )  # not begun: all of it
    total = sum(p["left_core_hours"] for p in parts)
    assert (
        f"In all: 1 of 16 runs finished, 1 carried; {total:.1f} core-hours left at the Test CPU "
        "rates" in out
    )


def test_progress_refuses_a_rate_file_without_a_parts_configuration(plan_file, tmp_path):
    sac = plan_configs(load_plan(plan_file), None, {}, "sac")
    rate_file(tmp_path / "rates.json", sac[:1], {}, 0.01)
    (tmp_path / "runs").mkdir()
    code, _, err = redq(
        "records", "progress", tmp_path / "runs", "--plan", plan_file, "--rates",
        tmp_path / "rates.json",
    )  # fmt: skip
    assert code == 2 and len(err.splitlines()) == 1
    assert "has no rate for CROSSQ_alphaauto-LunarLander-s0" in err
