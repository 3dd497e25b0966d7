"""`redq eval --bias`: the critics' normalised Q bias, after the REDQ paper's analysis.

For each evaluated episode with steps t = 0..T-1 (state s_t, policy action
a_t in [-1, 1]^|A|, reward r_t):
  G_{T-1} = r_{T-1},   G_t = r_t + gamma * (G_{t+1} - alpha * log pi(a_{t+1} | s_{t+1}))
is the soft Monte Carlo return-to-go, the quantity the critics are trained
to estimate (gamma from config.json, alpha = exp(log_alpha) at the
checkpoint). The entropy term needs sampled actions, so it is included only
with `--stochastic` (the paper's setting); with deterministic actions it is
left out (log pi of tanh(mean) is no sample) and G_t is the plain discounted
return; the result says which ("entropy_bonus").
Q_t is the mean over the N online critics of Q_i(s_t, a_t), in eval mode
(no dropout).
Pairs used: every step of an episode that terminated (its return-to-go is
complete); in an episode cut off by a time limit (or --max-steps) the critics
value the future past the cut, which G does not see, so only steps with
gamma^(T - t) <= 0.01 are used (gamma = 0.99: t <= T - 459).
Over all used pairs of all episodes pooled, with Gbar = mean of G_t:
  normalised bias b_t = (Q_t - G_t) / |Gbar|
and the result reports mean(b), std(b) (population, ddof 0), the number of
pairs, mean Q and Gbar. They are null when no pair qualifies or Gbar == 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from redq_cli.algo.nets import CriticEnsemble
from redq_cli.train.rollout import Episode

BIAS_TAIL = 0.01  # a truncated episode's step t is used when gamma^(T - t) <= BIAS_TAIL


@dataclass
class BiasStats:
    pairs: int
    mean_normalised_bias: Optional[float]
    std_normalised_bias: Optional[float]
    mean_q: Optional[float]
    mean_return_to_go: Optional[float]
    entropy_bonus: bool
    alpha: float
    gamma: float
    note: str = ""


def soft_returns_to_go(
    rewards: np.ndarray, log_probs: Optional[np.ndarray], gamma: float, alpha: float
) -> np.ndarray:
    """G_t = r_t + gamma (G_{t+1} - alpha log pi_{t+1}), G_{T-1} = r_{T-1}; no entropy term if
    log_probs is None."""
    rewards = np.asarray(rewards, dtype=np.float64)
    out = np.zeros_like(rewards)
    following = 0.0  # G_{t+1} - alpha log pi_{t+1}
    for t in range(len(rewards) - 1, -1, -1):
        out[t] = rewards[t] + gamma * following
        bonus = 0.0 if log_probs is None else alpha * float(log_probs[t])
        following = out[t] - bonus
    return out


def usable_steps(
    length: int, terminated: bool, gamma: float, tail: float = BIAS_TAIL
) -> np.ndarray:
    """Boolean mask over t = 0..T-1 of the pairs the bias uses (see the module docstring)."""
    t = np.arange(length)
    if terminated:
        return np.ones(length, dtype=bool)
    return gamma ** (length - t).astype(np.float64) <= tail


def q_bias(
    episodes: list[Episode],
    q_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    gamma: float,
    alpha: float,
    entropy_bonus: bool,
    tail: float = BIAS_TAIL,
) -> BiasStats:
    """Normalised Q bias over the usable (s_t, a_t) of recorded episodes; q_fn(obs[B, d], act[B, a])
    -> Q[B]."""
    q_all, g_all = [], []
    for ep in episodes:
        mask = usable_steps(ep.length, ep.terminated, gamma, tail)
        if not mask.any():
            continue
        log_probs = np.asarray(ep.log_probs, dtype=np.float64) if entropy_bonus else None
        g_all.append(soft_returns_to_go(np.asarray(ep.rewards), log_probs, gamma, alpha)[mask])
        obs, act = np.asarray(ep.observations)[mask], np.asarray(ep.actions)[mask]
        q_all.append(np.asarray(q_fn(obs, act), dtype=np.float64).reshape(-1))
    stats = BiasStats(0, None, None, None, None, entropy_bonus, alpha, gamma)
    if not g_all:
        h = "never" if gamma >= 1 else f"{math.ceil(math.log(tail) / math.log(gamma))} steps"
        stats.note = (
            f"no (state, action) pair qualifies: no episode terminated and a truncated episode's "
            f"step must be at least {h} before its cut-off (gamma^(T-t) <= {tail})"
        )
        return stats
    q, g = np.concatenate(q_all), np.concatenate(g_all)
    stats.pairs, stats.mean_q, stats.mean_return_to_go = len(g), float(q.mean()), float(g.mean())
    if g.mean() == 0:
        stats.note = "the mean return-to-go is 0: the normalised bias is undefined"
        return stats
    normalised = (q - g) / abs(g.mean())
    stats.mean_normalised_bias, stats.std_normalised_bias = (
        float(normalised.mean()),
        float(normalised.std()),
    )
    return stats


def ensemble_q(
    critics: CriticEnsemble, device: torch.device
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Mean over the N critics of Q_i(s, a), evaluated in batches."""

    def q_fn(obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        values = []
        with torch.no_grad():
            for start in range(0, len(obs), 4096):
                o = torch.as_tensor(obs[start : start + 4096], dtype=torch.float32, device=device)
                a = torch.as_tensor(act[start : start + 4096], dtype=torch.float32, device=device)
                values.append(critics(o, a).mean(dim=0).cpu().numpy())
        return np.concatenate(values) if values else np.zeros(0)

    return q_fn
