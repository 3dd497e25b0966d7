"""One episode with a policy: shared by training evaluations, `eval` and `render`.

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


def policy_action(policy, obs: np.ndarray, device: torch.device, deterministic: bool,
                  generator: Optional[torch.Generator] = None) -> tuple[np.ndarray, float]:
    """Action in [-1, 1] (tanh of the mean when deterministic) and its log-prob (nan if deterministic)."""
    from redq_cli.algo.nets import squashed_gaussian_log_prob

    with torch.no_grad():
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device).unsqueeze(0)
        mean, log_std = policy.distribution(obs_t)
        if deterministic:
            return torch.tanh(mean).squeeze(0).cpu().numpy(), float("nan")
        noise = torch.randn(mean.shape, generator=generator, device="cpu").to(device)
        pre_tanh = mean + log_std.exp() * noise
        log_prob = squashed_gaussian_log_prob(mean, log_std, pre_tanh)
        return torch.tanh(pre_tanh).squeeze(0).cpu().numpy(), float(log_prob.item())


def run_episode(env, policy, seed: int, device: torch.device, deterministic: bool = True,
                generator: Optional[torch.Generator] = None, record: bool = False,
                render: bool = False, on_frame: Optional[Callable[[np.ndarray], None]] = None) -> Episode:
    """Play one episode from env.reset(seed=seed) until termination or truncation."""
    for episode in iter_episode(env, policy, seed, device, deterministic, generator, record):
        if render:
            _keep_frame(env, episode, on_frame)
    return episode


def iter_episode(env, policy, seed: int, device: torch.device, deterministic: bool = True,
                 generator: Optional[torch.Generator] = None, record: bool = False) -> Iterator[Episode]:
    """The episode so far, yielded after the reset and after every step (the env then shows that state).

    Pull-style, so a caller can step several episodes side by side (`redq render --grid`).
    """
    scaler = ActionScaler(env.action_space)
    episode = Episode(seed=seed)
    obs, _ = env.reset(seed=seed)
    yield episode
    while True:
        action, log_prob = policy_action(policy, obs, device, deterministic, generator)
        next_obs, reward, terminated, truncated, _ = env.step(scaler.to_env(action))
        episode.ret += float(reward)
        episode.length += 1
        if record:
            episode.observations.append(np.asarray(obs, dtype=np.float32))
            episode.actions.append(action.astype(np.float32))
            episode.rewards.append(float(reward))
            episode.log_probs.append(log_prob)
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
