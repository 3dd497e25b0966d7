"""What the per-algorithm updates share: the named parts an implementation may wrap or replace,
and the draw of the next actions.

An algorithm's `update(agent, batches, parts)` calls `parts.critic_step` and `parts.policy_step`:
its own plain functions, or what a `--kernels` implementation made of them, chosen once by name
where the agent is built (make_agent.py), as LeanRL wraps its plain functions in one place.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Callable

import torch
from torch import nn

from redq_cli.algo.buffer import Batch
from redq_cli.algo.nets import TanhGaussianPolicy, sample_squashed_gaussian


@dataclass
class NextActions:
    """a~' ~ pi(.|s') for one minibatch's next observations, and log pi(a~'|s') (fp32)."""

    action: torch.Tensor
    log_prob: torch.Tensor


@dataclass(frozen=True)
class Parts:
    """The parts of an update that an implementation may wrap or replace, by name."""

    # pi(.|s)'s mean and log std where no gradient is needed: acting and the next actions
    distribution: Callable[[TanhGaussianPolicy, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
    critic_step: Callable[..., tuple[torch.Tensor, torch.Tensor]]  # (agent, batch, a~'[, subset])
    policy_step: Callable[..., torch.Tensor]  # (agent, obs) -> the policy loss


def plain_parts(agent: Any, algorithm: ModuleType) -> Parts:
    """The algorithm's own critic_step and policy_step, and the policy module's distribution."""
    return Parts(TanhGaussianPolicy.distribution, algorithm.critic_step, algorithm.policy_step)


@dataclass(frozen=True)
class Implementation:
    """One `--kernels` name: the critics' class it builds and the parts it gives the update."""

    name: str  # what ran, as status.json records it
    critic_class: type  # the CriticEnsemble (sub)class of the critics and targets make_agent builds
    parts: Callable[[Any, ModuleType], Parts]  # (agent, algorithm module) -> the update's parts
    describe: Callable[[Any, Any], str]  # (cfg, KernelChoice) -> the update path in words


@torch.no_grad()
def sample_next_actions(
    agent: Any, batches: list[Batch], distribution: Callable
) -> list[NextActions]:
    """a~' ~ pi(.|s') and log pi(a~'|s') for every minibatch given, in one policy pass."""
    next_obs = torch.cat([batch.next_obs for batch in batches])
    with agent.autocast():
        action, log_prob = sample_squashed_gaussian(*distribution(agent.policy, next_obs))
    chunks = zip(action.chunk(len(batches)), log_prob.float().chunk(len(batches)))
    return [NextActions(a, lp) for a, lp in chunks]


@contextmanager
def training_mode(module: nn.Module):
    """Batch statistics (and their running update) inside; eval mode, the resting state, after."""
    module.train()
    try:
        yield
    finally:
        module.eval()
