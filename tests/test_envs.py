"""Box2D envs whose episodes depend only on their seed and actions
(the resume's replay relies on it)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from conftest import TINY, assert_same_run, redq

from redq_cli.algo.envs import make_env

ENVS = {"BipedalWalker-v3": {}, "LunarLander-v3": {"continuous": True}}


def random_episode(env, seed: int, rng: np.random.Generator, limit: int) -> tuple[list, list]:
    """Run one seeded episode of uniform random actions; its actions and observations."""
    obs, _ = env.reset(seed=seed)
    actions, observations = [], [obs]
    for _ in range(limit):
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        actions.append(action)
        observations.append(obs)
        if terminated or truncated:
            break
    return actions, observations


def replay(env, seed: int, actions: list) -> list:
    obs, _ = env.reset(seed=seed)
    return [obs] + [env.step(action)[0] for action in actions]


@pytest.mark.parametrize("env_id", list(ENVS))
@pytest.mark.parametrize("earlier", [2, 3, 5])
def test_an_episode_replays_the_same_in_a_new_env_after_other_episodes(env_id, earlier):
    # Without a new Box2D world per episode, BipedalWalker fails this for each of these counts of
    # earlier episodes (its observations come apart by up to ~3), though not for every count.
    rng = np.random.default_rng(0)
    used = make_env(env_id, ENVS[env_id])
    for seed in range(100, 100 + earlier):
        random_episode(used, seed, rng, limit=200)
    actions, observations = random_episode(used, 7, rng, limit=300)
    assert len(actions) > 20
    replayed = replay(make_env(env_id, ENVS[env_id]), 7, actions)
    assert all(np.array_equal(a, b) for a, b in zip(observations, replayed, strict=True))


@pytest.mark.parametrize("env_id", list(ENVS))
def test_a_new_env_runs_as_gymnasiums_own(env_id):
    """The wrapper changes nothing a fresh env would do: the first episode equals gymnasium's."""
    import gymnasium as gym

    actions, observations = random_episode(
        make_env(env_id, ENVS[env_id]), 3, np.random.default_rng(1), 300
    )
    raw = replay(gym.make(env_id, **ENVS[env_id]), 3, actions)
    assert all(np.array_equal(a, b) for a, b in zip(observations, raw, strict=True))


def _train(runs_dir, steps):
    return [
        "train",
        "bipedal",
        "--algo",
        "sac",
        "--alpha",
        "0.05",
        "--steps",
        str(steps),
        "--eval-every",
        "10000",
        "--save-every",
        "250",
        "--seed",
        "2",
        "--name",
        "run",
        "--runs-dir",
        str(runs_dir),
        *TINY,
    ]


@pytest.mark.slow  # 2,000 BipedalWalker steps
def test_a_bipedalwalker_run_resumed_mid_episode_equals_one_go(tmp_path):
    redq(*_train(tmp_path / "one_go", 1100), check=True)
    redq(*_train(tmp_path / "resumed", 900), check=True)
    run = tmp_path / "resumed" / "run"
    with open(run / "episodes.csv") as f:
        ends = np.cumsum([int(row["length"]) for row in csv.DictReader(f)])
    assert (
        len(ends) >= 4 and 900 not in ends
    )  # stopped mid-episode, after earlier episodes in the same env
    proc = redq("resume", run, "--steps", "1100", "--quiet", check=True)
    assert "warning" not in proc.stdout + proc.stderr
    assert_same_run(tmp_path / "one_go" / "run", run)
    assert json.loads((run / "status.json").read_text())["step"] == 1100
