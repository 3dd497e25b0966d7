"""Every episode's reset seed, recovered by making again the draws the trainer made.

A carry keeps the replay buffer as actions and reset seeds (sweep/replay_carry.py), but a run's
folder records only the seed of its unfinished episode. The others follow from what is recorded:
the trainer draws from one numpy Generator seeded with --seed (train/trainer.py), in this order,
and nothing else draws from it (evaluations and videos have seeds of their own):

- before the first step, the first episode's seed;
- at step t (counting from 0): a uniform warm-up action while t < start_steps; after the
  transition is stored, once t + 1 >= start_steps, the indices of `utd` minibatches over the
  min(t + 1, buffer_size) transitions held (algo/buffer.py `sample`); when the episode ends at
  step t + 1 (episodes.csv's `step`), the next episode's seed.

Drawing the same again ends in the Generator state the checkpoint saved, and at the seed of its
unfinished episode. Those two equalities are checked: a change to the trainer's draws, a session
that started a fresh episode (a resume whose replay failed) or an episodes.csv that lost a row
makes the recovery fail, and the carry then keeps the buffer as stored. tests/test_compact_carry.py
checks this module against the seeds a real run used.
"""

from __future__ import annotations

from typing import Any

import numpy as np

SEED_BOUND = 2**31 - 1  # Trainer.begin_episode: int(rng.integers(0, 2**31 - 1))


class SeedsNotRecovered(Exception):
    """The draws made again do not end where the checkpoint says the trainer's ended."""


def recover_episode_seeds(
    cfg: Any, act_dim: int, step: int, episode_ends: list[int], saved_state: dict, partial_seed: int
) -> list[int]:
    """The reset seed of every episode up to `step`, the unfinished one last.

    `cfg` is the run's RunConfig (seed, start_steps, utd, batch_size, buffer_size);
    `episode_ends` the steps at which its episodes ended (increasing, none past `step`);
    `saved_state` and `partial_seed` what the checkpoint at `step` saved."""
    if any(b <= a for a, b in zip(episode_ends, episode_ends[1:])) or (
        episode_ends and not 0 < episode_ends[0] <= episode_ends[-1] <= step
    ):
        raise SeedsNotRecovered("episodes.csv's steps are not increasing up to the checkpoint")
    rng = np.random.default_rng(cfg.seed)
    seeds = [int(rng.integers(0, SEED_BOUND))]
    ends = set(episode_ends)
    draws = cfg.utd * cfg.batch_size
    for t in range(step):
        if t < cfg.start_steps:
            rng.uniform(-1.0, 1.0, size=(act_dim,))
        if t + 1 >= cfg.start_steps:
            rng.integers(0, min(t + 1, cfg.buffer_size), size=draws)
        if t + 1 in ends:
            seeds.append(int(rng.integers(0, SEED_BOUND)))
    if rng.bit_generator.state != saved_state or seeds[-1] != partial_seed:
        raise SeedsNotRecovered(
            "drawing the trainer's random numbers again does not end in the "
            "state its checkpoint saved"
        )
    return seeds


__all__ = ["SEED_BOUND", "SeedsNotRecovered", "recover_episode_seeds"]
