"""The fused implementation's networks: the same modules and parameters as algo/nets.py, other arithmetic.

- `FusedReluEnsemble`: a plain ReLU `CriticEnsemble` (no dropout, LayerNorm
  or batch renorm) whose forward runs ensemble_mlp.py's fused forward and
  hand-written backward. `use_fused_forward` re-classes an ensemble the
  agent already built, in place (as torch.nn.utils.parametrize does), so
  its parameters, the optimizer over them and the state_dict keys stay.
- `distribution_without_autograd`: pi(.|s) for acting and for the targets'
  next actions (no gradient), with the trunk's casts written out and the
  sign-bit ReLU. Same numbers as `policy.distribution` (bit for bit in fp32),
  at about a fifth of the cost in bf16 on the development CPU, where
  autocast's per-layer casts and bf16 `relu` dominate a policy pass.
  policy_gradient.py keeps the trunk's earlier outputs for its backward.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from redq_cli.algo.kernels.ensemble_mlp import ensemble_relu_mlp, relu_by_sign_bit_
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy, compute_dtype, full_precision


class FusedReluEnsemble(CriticEnsemble):
    """N plain ReLU critics evaluated by ensemble_mlp.py (fused forward, hand-written backward)."""

    def forward(self, obs: torch.Tensor, act: torch.Tensor,
                members: Optional[torch.Tensor] = None, detach_params: bool = False) -> torch.Tensor:
        x = self.joint_input(obs, act, members)
        return ensemble_relu_mlp(x, self.stacked_params(members, detach_params), compute_dtype(x))


def use_fused_forward(ensemble: CriticEnsemble) -> None:
    """Run `ensemble` through the fused kernels from now on (its parameters and state stay the same objects)."""
    if ensemble.dropout > 0 or ensemble.layer_norm or ensemble.batch_renorm:
        raise ValueError("the fused ensemble kernels handle plain ReLU critics only (no dropout, LayerNorm, renorm)")
    ensemble.__class__ = FusedReluEnsemble


def trunk_outputs_without_autograd(policy: TanhGaussianPolicy, obs: torch.Tensor) -> list[torch.Tensor]:
    """Every trunk layer's output (after its ReLU), first to last: explicit casts, sign-bit ReLU."""
    dtype = compute_dtype(obs)
    outputs = []
    with full_precision(obs):
        h = obs.to(dtype)
        for layer in policy.trunk:
            if isinstance(layer, nn.Linear):
                h = torch.addmm(layer.bias.to(dtype), h, layer.weight.t().to(dtype))
            elif isinstance(layer, nn.ReLU):
                h = relu_by_sign_bit_(h)
                outputs.append(h)
            else:
                raise ValueError("the explicit trunk handles Linear and ReLU layers only (not batch renorm)")
    return outputs


def distribution_without_autograd(policy: TanhGaussianPolicy, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """`policy.distribution(obs)` for no-gradient use, through the explicit trunk."""
    return policy.heads(trunk_outputs_without_autograd(policy, obs)[-1])
