"""`--kernels fused`: the plain update (updates/redq.py) with three parts computed another way.

    critics and targets   FusedReluEnsemble (fused_nets.py, ensemble_mlp.py): make_agent builds the
                          ensemble of this class, so its forward and backward are the fused ones
    acting, next actions  the explicit trunk without autograd (fused_nets.py)
    policy gradient       written out (policy_gradient.py), in fp32; under bf16 it stays on autograd

Same update step for step and draw for draw. It runs SAC and REDQ only: plain ReLU critics, not
DroQ's dropout and LayerNorm nor CrossQ's batch renormalization, and not --compile.
"""

from __future__ import annotations

from functools import partial
from types import ModuleType

import torch

from redq_cli.algo.kernels import KernelChoice
from redq_cli.algo.kernels.fused_nets import FusedReluEnsemble, distribution_without_autograd
from redq_cli.algo.kernels.policy_gradient import policy_loss_with_gradient
from redq_cli.algo.updates.parts import Implementation, Parts


def written_out_policy_gradient(agent, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """updates/redq.py's `policy_gradient`, the gradient written out (policy_gradient.py)."""
    return policy_loss_with_gradient(agent.policy, agent.critic_ensemble, obs, agent.alpha)


def fused_parts(agent, algorithm: ModuleType) -> Parts:
    """The algorithm's critic_step as it is (its critics are fused), its policy_step on the
    written-out gradient (fp32), and pi(.|s) through the explicit trunk."""
    policy_step = algorithm.policy_step
    if agent.cfg.precision == "fp32":
        policy_step = partial(algorithm.policy_step, policy_gradient=written_out_policy_gradient)
    return Parts(distribution_without_autograd, algorithm.critic_step, policy_step)


def describe(cfg, choice: KernelChoice) -> str:
    policy = (
        "written-out gradient (policy_gradient.py)"
        if cfg.precision == "fp32"
        else "autograd (the written-out gradient is fp32 only)"
    )
    return (
        f"fused: critics through the fused ensemble backward (ensemble_mlp.py); policy step: "
        f"{policy}; acting and next actions: explicit trunk (fused_nets.py)"
    )


FUSED = Implementation("fused", FusedReluEnsemble, fused_parts, describe)
