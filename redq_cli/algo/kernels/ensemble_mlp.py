"""The critic ensemble's ReLU MLP with a hand-written backward (`fused_nets.FusedReluEnsemble`
runs it): one pass over memory per step, bf16 hidden products under `--precision bf16`, ReLU on
the sign bits. Dropout and LayerNorm (DroQ) have none here. The formulas and the measurements:
docs/performance.md, "How each implementation computes".
"""

from __future__ import annotations

import torch

from redq_cli.algo.nets import full_precision

_SIGNED_VIEW = {torch.float32: torch.int32, torch.bfloat16: torch.int16}


def relu_by_sign_bit_(h: torch.Tensor) -> torch.Tensor:
    """In-place ReLU: clear every value whose sign bit is set (CPU; elsewhere the native relu_)."""
    if h.device.type != "cpu":
        return h.relu_()
    h.view(_SIGNED_VIEW[h.dtype]).clamp_min_(0)
    return h


def relu_mask_backward(grad: torch.Tensor, relu_out: torch.Tensor) -> torch.Tensor:
    """grad where the ReLU's output is > 0, else 0 (one fused pass; on CPU over the integer
    views)."""
    if grad.device.type != "cpu":
        return torch.ops.aten.threshold_backward(grad, relu_out, 0)
    ints = _SIGNED_VIEW[grad.dtype]
    return torch.ops.aten.threshold_backward(grad.view(ints), relu_out.view(ints), 0).view(
        grad.dtype
    )


def _forward(x: torch.Tensor, params: tuple[torch.Tensor, ...], dtype: torch.dtype):
    """q and what backward needs: the hidden weights cast once, the input of every layer, h_L in
    fp32."""
    hidden_params = [p.to(dtype) for p in params[:-2]]  # one cast per update, reused by backward
    activations = [x.to(dtype)]  # [input, h_1, ..., h_L]
    for w, b in zip(hidden_params[0::2], hidden_params[1::2]):
        activations.append(relu_by_sign_bit_(torch.baddbmm(b, activations[-1], w)))
    last = activations[-1].float()
    q = torch.baddbmm(params[-1], last, params[-2])
    return q, hidden_params, activations, last


class EnsembleReluMLP(torch.autograd.Function):
    """q[K, B, 1] = MLP_k(x[K, B, in]) for each of the K stacked critics, with a fused backward."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, dtype: torch.dtype, *params: torch.Tensor) -> torch.Tensor:
        with full_precision(x):
            q, hidden_params, activations, last = _forward(x, params, dtype)
        ctx.dtype, ctx.n_activations = dtype, len(activations)
        ctx.save_for_backward(*activations, last, *hidden_params[0::2], params[-2])
        return q

    @staticmethod
    def backward(ctx, grad_q: torch.Tensor):
        n, saved = ctx.n_activations, ctx.saved_tensors
        activations, last, hidden_weights, w_out = saved[:n], saved[n], saved[n + 1 : -1], saved[-1]
        with full_precision(grad_q):
            grad_x, grads = _backward(
                grad_q.contiguous(),
                activations,
                last,
                hidden_weights,
                w_out,
                ctx.dtype,
                needs_x=ctx.needs_input_grad[0],
                needs_params=any(ctx.needs_input_grad[2:]),
            )
        return (grad_x, None, *grads)


def _backward(
    grad_q, activations, last, hidden_weights, w_out, dtype, needs_x: bool, needs_params: bool
):
    """The gradients of x and of [W_1, b_1, ..., W_out, b_out] (None where not needed) from
    dL/dq."""
    n = len(activations)
    grads: list = [None] * (2 * n)
    if needs_params:
        # (grad_q^T @ last)^T, not last^T @ grad_q: the same numbers, but a row-major pass over
        # `last` (6x faster)
        grads[-2] = torch.bmm(grad_q.transpose(1, 2), last).transpose(1, 2)
        grads[-1] = grad_q.sum(dim=1, keepdim=True)
    delta = torch.bmm(grad_q.to(dtype), w_out.to(dtype).transpose(1, 2))
    delta = relu_mask_backward(delta, activations[-1])
    grad_x = None
    for layer in range(n - 2, -1, -1):  # the hidden layers, top down
        h_in, w = activations[layer], hidden_weights[layer]
        if needs_params:
            grads[2 * layer] = torch.bmm(h_in.transpose(1, 2), delta).float()
            grads[2 * layer + 1] = delta.sum(dim=1, keepdim=True).float()
        if layer > 0:
            delta = relu_mask_backward(torch.bmm(delta, w.transpose(1, 2)), h_in)
        elif needs_x:
            grad_x = torch.bmm(delta, w.transpose(1, 2)).float()
    return grad_x, grads


def q_and_input_gradient(
    x: torch.Tensor, params: list[torch.Tensor], dtype: torch.dtype, grad_q: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """q[K, B] and d(sum(grad_q * q))/dx[K, B, in] for a constant grad_q, without autograd (no
    weight gradients)."""
    with full_precision(x):
        q, hidden_params, activations, last = _forward(x, tuple(params), dtype)
        grad_x, _ = _backward(
            torch.full_like(q, grad_q),
            activations,
            last,
            hidden_params[0::2],
            params[-2],
            dtype,
            needs_x=True,
            needs_params=False,
        )
    return q.squeeze(-1), grad_x


def ensemble_relu_mlp(
    x: torch.Tensor, params: list[torch.Tensor], dtype: torch.dtype
) -> torch.Tensor:
    """q[K, B] for x[K, B, in]; params = [W_1, b_1, ..., W_out, b_out] as [K, in, out] / [K, 1,
    out]."""
    if torch.is_grad_enabled() and (x.requires_grad or any(p.requires_grad for p in params)):
        return EnsembleReluMLP.apply(x, dtype, *params).squeeze(-1)
    with full_precision(x):
        return _forward(x, tuple(params), dtype)[0].squeeze(-1)
