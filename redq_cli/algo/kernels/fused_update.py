"""`FusedUpdate`: the update on the hand-written kernels, the second implementation beside algo/agent.py's.

The same update (agent.py's `AutogradUpdate.update`, step for step and draw for draw), with three parts
computed another way:

    critics and targets   FusedReluEnsemble (fused_nets.py, ensemble_mlp.py): make_agent builds the
                          ensemble of this class, so its forward and backward are the fused ones
    acting, next actions  the explicit trunk without autograd (fused_nets.py)
    policy gradient       written out (policy_gradient.py), in fp32; under bf16 it stays on autograd

It supports Algorithm 1 with plain ReLU critics only (`fused_unsupported_reason`: not DroQ's dropout and
LayerNorm, not CrossQ's batch renormalization, not --compile).
"""

from __future__ import annotations

import torch

from redq_cli.algo.agent import AutogradUpdate
from redq_cli.algo.kernels import KernelChoice
from redq_cli.algo.kernels.fused_nets import FusedReluEnsemble, distribution_without_autograd
from redq_cli.algo.kernels.policy_gradient import policy_loss_with_gradient


class FusedUpdate(AutogradUpdate):
    """Algorithm 1 on the fused critic kernels, the explicit policy trunk and (fp32) the written-out gradient."""

    name = "fused"
    critic_class = FusedReluEnsemble

    def action_distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return distribution_without_autograd(self.agent.policy, obs)

    def policy_gradient(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.cfg.precision != "fp32":
            return super().policy_gradient(obs)
        agent = self.agent
        return policy_loss_with_gradient(agent.policy, agent.critic_ensemble, obs, agent.alpha)

    def describe(self, choice: KernelChoice) -> str:
        policy = ("written-out gradient (policy_gradient.py)" if self.cfg.precision == "fp32"
                  else "autograd (the written-out gradient is fp32 only)")
        return (f"fused: critics through the fused ensemble backward (ensemble_mlp.py); policy step: {policy}; "
                "acting and next actions: explicit trunk (fused_nets.py)")
