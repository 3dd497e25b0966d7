"""One episode with a policy: shared by training evaluations, `eval`, `render`, `watch` and the
Python API.

In train/ because the trainer's periodic evaluations play these episodes; analysis/ uses it from
here.

Rollouts never touch the training RNG streams: episodes are reset with explicit
seeds, deterministic actions use no randomness, and stochastic actions draw
from a private torch.Generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator, Optional

import numpy as np
import torch

from redq_cli.algo.envs import ActionScaler


@dataclass
class Episode:
    seed: int
    ret: float = 0.0
    length: int = 0
    rewards: list[float] = field(default_factory=list)
    observations: list[np.ndarray] = field(default_factory=list)  # s_t for each step
    actions: list[np.ndarray] = field(default_factory=list)  # policy actions in [-1, 1]
    log_probs: list[float] = field(default_factory=list)  # log pi(a_t|s_t) (stochastic only)
    frames: list[np.ndarray] = field(default_factory=list)
    terminated: bool = False


def policy_actions(
    policy,
    obs: np.ndarray,
    device: torch.device,
    deterministic: bool,
    generator: Optional[torch.Generator] = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Actions in [-1, 1] for one observation [d] or a batch [B, d], and their log-probs (nan if
    deterministic).

    Deterministic: tanh of the mean. Stochastic: `policy.sample`, its noise from `generator` when
    given.
    """
    with torch.no_grad():
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device)
        single = obs_t.dim() == 1
        if single:
            obs_t = obs_t.unsqueeze(0)
        if deterministic:
            action = policy.deterministic(obs_t)
            log_prob = torch.full(action.shape[:-1], float("nan"))
        else:
            action, log_prob = policy.sample(obs_t, generator=generator)
        if single:
            action, log_prob = action.squeeze(0), log_prob.squeeze(0)
        return action.cpu().numpy(), log_prob.cpu().numpy()


def run_episode(
    env,
    policy,
    seed: int,
    device: torch.device,
    deterministic: bool = True,
    generator: Optional[torch.Generator] = None,
    record: bool = False,
    render: bool = False,
    on_frame: Optional[Callable[[np.ndarray], None]] = None,
) -> Episode:
    """Play one episode from env.reset(seed=seed) until termination or truncation."""
    for episode in iter_episode(env, policy, seed, device, deterministic, generator, record):
        if render:
            _keep_frame(env, episode, on_frame)
    return episode


def iter_episode(
    env,
    policy,
    seed: int,
    device: torch.device,
    deterministic: bool = True,
    generator: Optional[torch.Generator] = None,
    record: bool = False,
) -> Iterator[Episode]:
    """The episode so far, yielded after the reset and after every step (the env then shows that
    state).

    Pull-style, so a caller can step several episodes side by side (`redq render --grid`).
    """
    scaler = ActionScaler(env.action_space)
    episode = Episode(seed=seed)
    obs, _ = env.reset(seed=seed)
    yield episode
    while True:
        action, log_prob = policy_actions(policy, obs, device, deterministic, generator)
        next_obs, reward, terminated, truncated, _ = env.step(scaler.to_env(action))
        episode.ret += float(reward)
        episode.length += 1
        if record:
            episode.observations.append(np.asarray(obs, dtype=np.float32))
            episode.actions.append(action.astype(np.float32))
            episode.rewards.append(float(reward))
            episode.log_probs.append(float(log_prob))
        obs = next_obs
        episode.terminated = bool(terminated)
        yield episode
        if terminated or truncated:
            return


def _keep_frame(env, episode: Episode, on_frame) -> None:
    frame = env.render()
    if on_frame is not None:
        on_frame(frame)
    else:
        episode.frames.append(frame)


def evaluation_seeds(run_seed: int, episodes: int) -> list[int]:
    """A fixed set of evaluation seeds per run, disjoint from typical training seeds."""
    return [10_000_000 + 1000 * run_seed + i for i in range(episodes)]


def evaluate(env, policy, seeds: list[int], device: torch.device) -> list[Episode]:
    return [run_episode(env, policy, seed, device, deterministic=True) for seed in seeds]
