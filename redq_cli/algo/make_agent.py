"""`make_agent`: where an agent is built from its config, and the one place its update is chosen:
the algorithm (ALGORITHMS[cfg.algo], the update a reader reads), the implementation `--kernels`
resolves to (UPDATE_IMPLEMENTATIONS: the critics' class and the update parts it wraps or replaces)
and the networks. Adding an implementation: docs/performance.md, "Kernels".
"""

from __future__ import annotations

from functools import partial
from types import ModuleType
from typing import Optional

import torch

from redq_cli.algo.agent import Agent
from redq_cli.algo.batch_renorm import RenormSettings
from redq_cli.algo.config import RunConfig
from redq_cli.algo.kernel_choice import KernelChoice, resolve_kernels
from redq_cli.algo.kernels.compiled_update import COMPILED
from redq_cli.algo.kernels.fastest_matmul import FASTEST_MATMUL
from redq_cli.algo.kernels.fused_update import FUSED
from redq_cli.algo.kernels.sparse_dropout import SPARSE_DROPOUT
from redq_cli.algo.kernels.speed import compiled
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy
from redq_cli.algo.updates import crossq, redq
from redq_cli.algo.updates.parts import Implementation, Parts, plain_parts

ALGORITHMS: dict[str, ModuleType] = {"sac": redq, "redq": redq, "droq": redq, "crossq": crossq}


def autograd_parts(agent: Agent, algorithm: ModuleType) -> Parts:
    """The algorithm's own functions; with --compile, its critic_loss and policy_loss compiled."""
    if not agent.cfg.compile:
        return plain_parts(agent, algorithm)
    critic_loss = compiled(algorithm.critic_loss, agent.device)
    policy_loss = compiled(algorithm.policy_loss, agent.device)
    policy_gradient = partial(algorithm.policy_gradient, policy_loss=policy_loss)
    return Parts(
        TanhGaussianPolicy.distribution,
        partial(algorithm.critic_step, critic_loss=critic_loss),
        partial(algorithm.policy_step, policy_gradient=policy_gradient),
    )


def describe_autograd(cfg: RunConfig, choice: KernelChoice) -> str:
    return f"autograd: {choice.why}" + ("; torch.compile" if cfg.compile else "")


AUTOGRAD = Implementation("autograd", CriticEnsemble, autograd_parts, describe_autograd)
# What `--kernels` resolves to (KernelChoice.ran) -> how the update runs.
UPDATE_IMPLEMENTATIONS: dict[str, Implementation] = {
    impl.name: impl for impl in (AUTOGRAD, FUSED, COMPILED, SPARSE_DROPOUT, FASTEST_MATMUL)
}


def build_networks(
    cfg: RunConfig, obs_dim: int, act_dim: int, critic_class: type = CriticEnsemble
) -> tuple[TanhGaussianPolicy, CriticEnsemble]:
    """The policy and the critic ensemble a run's config describes (training and `redq eval`)."""
    renorm = RenormSettings(warmup=cfg.renorm_warmup) if cfg.batch_renorm else None
    policy = TanhGaussianPolicy(obs_dim, act_dim, cfg.policy_hidden, renorm=renorm)
    critics = critic_class(
        cfg.n_critics,
        obs_dim,
        act_dim,
        cfg.critic_hidden,
        dropout=cfg.dropout,
        layer_norm=cfg.layer_norm,
        renorm=renorm,
    )
    return policy, critics


def make_agent(
    cfg: RunConfig,
    obs_dim: int,
    act_dim: int,
    device: torch.device,
    recorded_kernels: Optional[str] = None,
) -> Agent:
    """The agent `cfg` describes, its update on the implementation `cfg.kernels` resolves to (or,
    given by a plain resume, `recorded_kernels`: the one status.json says it ran on, if it can)."""
    if cfg.algo == "crossq" and not cfg.batch_renorm:
        raise ValueError("CrossQ needs batch-renormalized networks (cfg.batch_renorm)")
    choice = resolve_kernels(cfg, recorded_kernels)
    implementation = UPDATE_IMPLEMENTATIONS[choice.ran]
    policy, critics = build_networks(cfg, obs_dim, act_dim, implementation.critic_class)
    return Agent(cfg, ALGORITHMS[cfg.algo], policy, critics, implementation, choice, device)
