"""The fused implementation's networks: the same modules and parameters as algo/nets.py, other
arithmetic. `FusedReluEnsemble` (a plain ReLU `CriticEnsemble` on ensemble_mlp.py's kernels),
`stacked_params` and `compute_dtype` (what the kernels take), and `distribution_without_autograd`
(pi(.|s) for acting and the targets, same numbers as `policy.distribution`); docs/performance.md.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from redq_cli.algo.kernels.ensemble_mlp import ensemble_relu_mlp, relu_by_sign_bit_
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy, full_precision


def compute_dtype(x: torch.Tensor) -> torch.dtype:
    """bf16 under bf16 autocast (--precision bf16), else fp32."""
    device = x.device.type
    if torch.is_autocast_enabled(device) and torch.get_autocast_dtype(device) == torch.bfloat16:
        return torch.bfloat16
    return torch.float32


def stacked_params(
    ensemble: CriticEnsemble, members: Optional[torch.Tensor] = None, detach: bool = False
) -> list[torch.Tensor]:
    """[W_1, b_1, ..., W_out, b_out] of the critics in `members` (all when None), in layer order."""
    params = []
    for w, b in zip(ensemble.weights, ensemble.biases):
        params.extend(ensemble.pick(w, b, members, detach))
    return params


class FusedReluEnsemble(CriticEnsemble):
    """N plain ReLU critics evaluated by ensemble_mlp.py (fused forward, hand-written backward)."""

    def __init__(
        self,
        n_critics: int,
        obs_dim: int,
        act_dim: int,
        hidden,
        dropout: float = 0.0,
        layer_norm: bool = False,
        renorm=None,
    ) -> None:
        if dropout > 0 or layer_norm or renorm is not None:
            raise ValueError(
                "the fused ensemble kernels handle plain ReLU critics only (no dropout, LayerNorm, "
                "renorm)"
            )
        super().__init__(n_critics, obs_dim, act_dim, hidden)

    def forward(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        members: Optional[torch.Tensor] = None,
        detach_params: bool = False,
    ) -> torch.Tensor:
        x = self.joint_input(obs, act, members)
        return ensemble_relu_mlp(x, stacked_params(self, members, detach_params), compute_dtype(x))


def trunk_outputs_without_autograd(
    policy: TanhGaussianPolicy, obs: torch.Tensor
) -> list[torch.Tensor]:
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
                raise ValueError(
                    "the explicit trunk handles Linear and ReLU layers only (not batch renorm)"
                )
    return outputs


def distribution_without_autograd(
    policy: TanhGaussianPolicy, obs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """`policy.distribution(obs)` for no-gradient use, through the explicit trunk."""
    return policy.heads(trunk_outputs_without_autograd(policy, obs)[-1])
