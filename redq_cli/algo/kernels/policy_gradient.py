"""The policy objective's gradient written out: the fused implementation's policy step in fp32
(kernels/fused_update.py; under bf16 it stays on autograd). The same gradient as autograd's for
updates/redq.py's policy loss, from one pass each way and no graph; the derivation:
docs/performance.md, "How each implementation computes".
"""

from __future__ import annotations

import torch
from torch import nn

from redq_cli.algo.kernels.ensemble_mlp import q_and_input_gradient, relu_mask_backward
from redq_cli.algo.kernels.fused_nets import stacked_params, trunk_outputs_without_autograd
from redq_cli.algo.nets import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    CriticEnsemble,
    TanhGaussianPolicy,
    squash,
    standard_noise,
)


@torch.no_grad()
def policy_loss_with_gradient(
    policy: TanhGaussianPolicy,
    critic_ensemble: CriticEnsemble,
    obs: torch.Tensor,
    alpha: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """L and log pi(a~|s), as the autograd policy loss returns them, with every policy parameter's
    .grad set to dL/dtheta.

    The action noise comes from `nets.standard_noise` and the action from `nets.squash`, as in
    `policy.sample`, so the random stream is the autograd path's. The critics get no gradient.
    """
    layers = [
        module for module in policy.trunk if isinstance(module, nn.Linear)
    ]  # each followed by a ReLU
    outputs = trunk_outputs_without_autograd(policy, obs)
    h, layer_inputs = outputs[-1], [obs, *outputs[:-1]]
    head_weight, head_bias = policy.joint_heads()
    mean, raw_log_std = torch.addmm(head_bias, h, head_weight.t()).chunk(2, dim=-1)
    log_std = raw_log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
    noise = standard_noise(mean)
    action, log_prob = squash(mean, log_std, noise)
    std = log_std.exp()

    n_critics, batch = critic_ensemble.n_critics, obs.shape[0]
    critic_input = torch.cat([obs, action], dim=-1).unsqueeze(0).expand(n_critics, batch, -1)
    q, grad_input = q_and_input_gradient(
        critic_input,
        stacked_params(critic_ensemble, detach=True),
        torch.float32,
        grad_q=-1.0 / (batch * n_critics),
    )
    loss = (alpha * log_prob - q.mean(dim=0)).mean()

    grad_action = grad_input.sum(dim=0)[:, obs.shape[1] :]
    grad_mean = grad_action * (1.0 - action * action) + (2.0 * alpha / batch) * action
    inside_clamp = (raw_log_std >= LOG_STD_MIN) & (raw_log_std <= LOG_STD_MAX)
    grad_log_std = (grad_mean * std * noise - alpha / batch) * inside_clamp
    grad_heads = torch.cat(
        [grad_mean, grad_log_std], dim=-1
    )  # dL/d(mean, log std before the clamp)
    _set_linear_grads(policy.mean, policy.log_std, grad_heads, h)
    delta = relu_mask_backward(grad_heads @ head_weight, h)
    for i in reversed(range(len(layers))):
        layers[i].weight.grad = delta.t() @ layer_inputs[i]
        layers[i].bias.grad = delta.sum(dim=0)
        if i > 0:
            delta = relu_mask_backward(delta @ layers[i].weight, layer_inputs[i])
    return loss, log_prob


def _set_linear_grads(
    mean_head: nn.Linear, log_std_head: nn.Linear, grad_out: torch.Tensor, h: torch.Tensor
) -> None:
    """The two heads' gradients from the joint head's output gradient [B, 2A] and its input h."""
    weight_grads = (grad_out.t() @ h).chunk(2, dim=0)
    bias_grads = grad_out.sum(dim=0).chunk(2)
    for head, weight_grad, bias_grad in zip((mean_head, log_std_head), weight_grads, bias_grads):
        head.weight.grad, head.bias.grad = weight_grad, bias_grad
