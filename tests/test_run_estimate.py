"""The cost before a run (train/run_estimate.py): `train` and `resume` print the expected duration
at this CPU kind's cached rate, time and cache it when there is none, say how to pick a cheaper run
when it is long, keep quiet with --quiet, and train exactly what they would have trained without
it."""

from __future__ import annotations

import json

import pytest
from conftest import TINY, assert_same_weights, final_tensors, only_run, read_rows, redq

from redq_cli.algo.cost import rate_key
from redq_cli.algo.options_to_config import config_from_options
from redq_cli.cpu_kind import cpu_kind, read_cpuinfo

LOUD = [a for a in TINY if a != "--quiet"]
RUN = (
    "train",
    "Pendulum-v1",
    "--algo",
    "sac",
    "--steps",
    "400",
    "--eval-every",
    "200",
    "--eval-episodes",
    "1",
    "--seed",
    "2",
    "--runs-dir",
)


def cache_file(tmp_path):
    return tmp_path / "cache" / "rates.json"


def test_train_times_the_rate_once_then_uses_the_cache(tmp_path):
    env = {"REDQ_CACHE_DIR": str(tmp_path / "cache")}
    first = redq(*RUN, tmp_path / "a", *LOUD, env=env, check=True)
    line = next(x for x in first.stdout.splitlines() if x.startswith("expected:"))
    assert "of training for 144 steps at" in line and "timed now" in line  # 400 - 256 warm-up steps
    assert first.stdout.index("expected:") < first.stdout.index(
        "run folder:"
    )  # before the first step
    cached = json.loads(cache_file(tmp_path).read_text())
    assert cached["cpu"] == cpu_kind()["label"] and len(cached["rates"]) == 1
    (entry,) = cached["rates"].values()
    assert entry["env_steps_per_s"] > 0 and entry["experiment_id"] == "SAC_alphaauto"
    second = redq(*RUN, tmp_path / "b", *LOUD, env=env, check=True)
    assert "; cached," in second.stdout and "timed now" not in second.stdout
    assert json.loads(cache_file(tmp_path).read_text()) == cached


def test_the_probe_changes_nothing_a_run_learns(tmp_path):
    env = {"REDQ_CACHE_DIR": str(tmp_path / "cache")}
    redq(*RUN, tmp_path / "quiet", *TINY, env=env, check=True)
    assert not cache_file(tmp_path).exists()  # --quiet: no line, no probe
    loud = redq(*RUN, tmp_path / "loud", *LOUD, env=env, check=True)
    assert "timed now" in loud.stdout
    quiet, probed = only_run(tmp_path / "quiet"), only_run(tmp_path / "loud")
    assert read_rows(quiet / "episodes.csv") == read_rows(probed / "episodes.csv")
    assert read_rows(quiet / "evals.csv") == read_rows(probed / "evals.csv")
    assert_same_weights(final_tensors(quiet), final_tensors(probed))


def write_cache(tmp_path, rate, argv):
    cfg = config_from_options(**argv)
    cache_file(tmp_path).parent.mkdir(parents=True, exist_ok=True)
    cache_file(tmp_path).write_text(
        json.dumps(
            {
                "cpu": cpu_kind()["label"],
                "rates": {rate_key(cfg, cfg.threads): {"env_steps_per_s": rate}},
            }
        )
    )


@pytest.mark.slow  # two runs for each damage
@pytest.mark.parametrize("damage", [True, "Infinity", 1e-300, -5.0])
def test_a_damaged_cached_rate_is_timed_again(tmp_path, damage):
    write_cache(
        tmp_path,
        1.0,
        {
            "env": "Pendulum-v1",
            "algo": "sac",
            "threads": 1,
            "steps": 400,
            "start_steps": 256,
            "batch_size": 64,
            "hidden": "32,32",
        },
    )
    with_rate = redq(
        *RUN, tmp_path / "kept", *LOUD, env={"REDQ_CACHE_DIR": str(tmp_path / "cache")}, check=True
    )
    assert (
        "at 1 env steps/s" in with_rate.stdout and "; cached," in with_rate.stdout
    )  # the key fits
    text = cache_file(tmp_path).read_text().replace("1.0}", json.dumps(damage) + "}")
    cache_file(tmp_path).write_text(text.replace('"Infinity"', "Infinity"))
    ran = redq(
        *RUN, tmp_path / "a", *LOUD, env={"REDQ_CACHE_DIR": str(tmp_path / "cache")}, check=True
    )
    assert "timed now" in ran.stdout


def test_a_long_run_says_how_to_pick_a_cheaper_one_and_resume_counts_what_is_left(tmp_path):
    write_cache(
        tmp_path,
        0.001,
        {
            "env": "Pendulum-v1",
            "algo": "redq",
            "threads": 1,
            "steps": 400,
            "start_steps": 256,
            "batch_size": 64,
            "hidden": "32,32",
        },
    )
    env = {"REDQ_CACHE_DIR": str(tmp_path / "cache")}
    fresh = redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "redq",
        "--steps",
        "260",  # 4 steps past the 256-step warm-up: the line comes before the first step
        "--eval-every",
        "0",
        "--runs-dir",
        tmp_path / "fresh",
        *LOUD,
        env=env,
        check=True,
    )
    line = next(x for x in fresh.stdout.splitlines() if x.startswith("expected:"))
    assert "about 1 h 07 min of training for 4 steps at 0.001 env steps/s" in line  # 4 / 0.001 s
    hint = fresh.stdout.splitlines()[fresh.stdout.splitlines().index(line) + 1]
    assert "that is a long run" in hint and "`--algo sac`" in hint and "`-N 5 -G 5`" in hint
    assert "--steps" not in hint  # a quarter of 260 steps is inside the 256-step warm-up
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "redq",
        "--steps",
        "260",
        "--eval-every",
        "0",
        "--runs-dir",
        tmp_path / "runs",
        *TINY,
        check=True,
    )
    resumed = redq("resume", only_run(tmp_path / "runs"), "--steps", "270", env=env, check=True)
    line = next(x for x in resumed.stdout.splitlines() if x.startswith("expected:"))
    assert "about 2 h 47 min of training for 10 steps" in line and "; cached," in line


def test_the_cpu_kind_tells_apart_what_the_model_name_does_not():
    block = (
        "vendor_id\t: AuthenticAMD\ncpu family\t: {family}\n"
        "model name\t: AMD EPYC\nflags\t\t: {flags}\n\n"
    )
    zen3 = read_cpuinfo(block.format(family=25, flags="fpu sse avx2 fma"))
    zen5 = read_cpuinfo(block.format(family=26, flags="avx2 avx512f avx512_bf16 fma"))
    assert zen3["model_name"] == zen5["model_name"] == "AMD EPYC"
    assert zen3["flags"] == ["avx2"] and zen5["flags"] == ["avx2", "avx512f", "avx512_bf16"]
    assert (zen3["family"], zen5["family"]) == ("25", "26")
