"""The policy objective's gradient written out: the fused implementation's policy gradient (fp32).

The objective (Algorithm 1, line 12) over B observations and the N critics:

    L = 1/B sum_b [ alpha log pi(a_b|s_b) - 1/N sum_i Q_i(s_b, a_b) ]
    a = tanh(u),   u = mu(s) + sigma(s) eps,   eps ~ N(0, I),   sigma = exp(log_sigma)
    log pi(a|s) = sum_j [ -eps_j^2 / 2 - log sigma_j - log(2 pi) / 2 - log(1 - a_j^2) ]

By the chain rule, with g_a = dL/da = -1/(B N) sum_i dQ_i/da (the critics'
input gradient, ensemble_mlp.q_and_input_gradient), d log(1 - tanh(u)^2)/du
= -2 tanh(u), and u - mu = sigma eps (so the Gaussian's own terms cancel in
the mean's gradient):

    dL/dmu        = c,   c = g_a (1 - a^2) + (2 alpha / B) a
    dL/dlog_sigma = (c sigma eps - alpha / B), where log_sigma is inside its clamp, else 0

and from the two heads back through the ReLU trunk like any MLP. This is
the same gradient that autograd computes for the policy loss in updates/redq.py (a test
checks it to 1e-6), from one pass each way and no autograd graph: the
policy step is about 40% of a SAC environment step on the development CPU,
and autograd's ~200 operations for it are mostly small ones.

It is the fused implementation's policy step in fp32 (kernels/fused_update.py);
under bf16 the fused implementation keeps the policy step on autograd.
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
    """L and log pi(a~|s), as the autograd policy loss returns them, with every policy parameter's .grad set
    to dL/dtheta.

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
