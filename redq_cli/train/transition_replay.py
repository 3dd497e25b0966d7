"""The transitions an episode stored in the replay buffer, made again by replaying the episode.

An episode of our envs depends only on its reset seed and its actions: LunarLander's reset builds a
new Box2D world, and BipedalWalker gets one from algo/box2d_world.py (gymnasium's reuses its world,
whose contact state then leaks from one episode into the next); neither keeps anything else across
episodes, and reset(seed=...) reseeds the env's generator. So resetting an env with the seed and
stepping it with the stored actions gives the stored rows back, made as Trainer.training_step makes
them: the env is stepped with ActionScaler.to_env of the stored float32 action, and each row is
written into float32 arrays by assignment, as ReplayBuffer.add writes it.

Whether that holds for a given run is never assumed: a carry compares the replayed rows with the
stored ones before it keeps a buffer this way, and a restore checks them against their checksums
(sweep/replay_carry.py).
"""

from __future__ import annotations

import hashlib

import numpy as np

from redq_cli.algo.buffer import TRANSITION_FIELDS
from redq_cli.algo.envs import ActionScaler


class EpisodeEndedEarly(Exception):
    """The env ended the episode while actions were left: these are not its actions."""


def replay_rows(
    env, scaler: ActionScaler, seed: int, actions: np.ndarray, skip: int = 0
) -> dict[str, np.ndarray]:
    """The buffer rows of actions[skip:] of the episode reset with `seed`; the first `skip`
    actions (the episode's part before the rows wanted) are stepped through and not kept."""
    obs, _ = env.reset(seed=int(seed))
    count = len(actions) - skip
    dim = env.observation_space.shape[0]
    rows = {
        "obs": np.zeros((count, dim), np.float32),
        "act": np.zeros((count, actions.shape[1]), np.float32),
        "rew": np.zeros(count, np.float32),
        "next_obs": np.zeros((count, dim), np.float32),
        "terminated": np.zeros(count, np.float32),
    }
    for i, action in enumerate(actions):
        next_obs, reward, terminated, truncated, _ = env.step(scaler.to_env(action))
        if i >= skip:
            row = i - skip
            rows["obs"][row], rows["act"][row], rows["rew"][row] = obs, action, reward
            rows["next_obs"][row], rows["terminated"][row] = next_obs, float(terminated)
        if (terminated or truncated) and i + 1 < len(actions):
            raise EpisodeEndedEarly(f"the episode ended after {i + 1} of {len(actions)} actions")
        obs = next_obs
    return rows


def rows_digest(rows: dict[str, np.ndarray]) -> bytes:
    """sha256 of the rows' float32 bytes, field after field in the buffer's order."""
    digest = hashlib.sha256()
    for field in TRANSITION_FIELDS:
        digest.update(np.ascontiguousarray(rows[field], dtype=np.float32).tobytes())
    return digest.digest()


def same_rows(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Equal bytes in every field (so -0.0 and 0.0 differ, and a NaN equals the same NaN)."""
    return all(
        np.ascontiguousarray(a[f], dtype=np.float32).tobytes()
        == np.ascontiguousarray(b[f], dtype=np.float32).tobytes()
        for f in TRANSITION_FIELDS
    )


__all__ = ["EpisodeEndedEarly", "replay_rows", "rows_digest", "same_rows"]
