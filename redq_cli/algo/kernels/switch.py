"""`choose_kernels`: the one place an agent's update is bound to an implementation, at construction.

The agent (algo/agent.py) is the reference implementation: plain autograd
methods. Here, once, the run's resolved `--kernels` choice replaces some of
those methods on the agent instance and re-classes its critic ensembles:

    fused     critic_ensemble, target_ensemble -> FusedReluEnsemble (ensemble_mlp.py)
              action_distribution              -> the explicit trunk (fused_nets.py)
              policy_gradient                  -> written out (policy_gradient.py; fp32 only)
    autograd  nothing replaced
    --compile critic_objective, policy_loss    -> torch.compile'd (always on autograd)

Acting, the targets' next actions and both gradient steps then run on that
implementation; the models' own forward methods never branch on it.
"""

from __future__ import annotations

from functools import partial

import torch

from redq_cli.algo.kernels import KernelChoice, resolve_kernels
from redq_cli.algo.kernels.fused_nets import distribution_without_autograd, use_fused_forward
from redq_cli.algo.kernels.policy_gradient import policy_loss_with_gradient
from redq_cli.algo.kernels.speed import compiled


def choose_kernels(cfg, agent) -> KernelChoice:
    """Bind `agent` (built, optimizers included) to the implementation `cfg.kernels` resolves to; return it."""
    choice = resolve_kernels(cfg)
    if choice.fused:
        use_fused_forward(agent.critic_ensemble)
        if agent.target_ensemble is not None:
            use_fused_forward(agent.target_ensemble)
        agent.action_distribution = partial(distribution_without_autograd, agent.policy)
        if cfg.precision == "fp32":
            agent.policy_gradient = partial(_written_out_policy_gradient, agent)
    if cfg.compile:
        agent.critic_objective = compiled(agent.critic_objective, agent.device)
        agent.policy_loss = compiled(agent.policy_loss, agent.device)
    return choice


def _written_out_policy_gradient(agent, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return policy_loss_with_gradient(agent.policy, agent.critic_ensemble, obs, agent.alpha)


def describe_update_path(choice: KernelChoice, cfg) -> str:
    """What the update runs on, in words (status.json's and the checkpoints' `agent.update_path`)."""
    if not choice.fused:
        return f"autograd: {choice.why}" + ("; torch.compile" if cfg.compile else "")
    policy = ("written-out gradient (policy_gradient.py)" if cfg.precision == "fp32"
              else "autograd (the written-out gradient is fp32 only)")
    return (f"fused: critics through the fused ensemble backward (ensemble_mlp.py); policy step: {policy}; "
            "acting and next actions: explicit trunk (fused_nets.py)")
