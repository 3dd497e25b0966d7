"""Batch Renormalization (Ioffe 2017) as CrossQ's authors use it, for the critic ensemble and the
policy: one shape-generic layer, statistics per leading index, in fp32. The formulas, the warm-up
and why a dead ReLU unit's NaN gradient is harmless: docs/crossq.md, "The layer".
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class RenormSettings:
    """The layer's constants; CrossQ's values are the defaults, only the warm-up is a run
    setting."""

    warmup: int = 100_000  # training-mode calls with plain batch statistics (r = 1, d = 0)
    momentum: float = 0.99  # Flax convention: running = momentum * running + (1 - momentum) * batch
    eps: float = 1e-3
    r_max: float = 3.0
    d_max: float = 5.0


class BatchRenorm(nn.Module):
    """Normalises the last axis of x[*lead, B, F] over its batch axis, with statistics per leading
    index."""

    def __init__(
        self,
        width: int,
        lead_shape: tuple[int, ...] = (),
        settings: RenormSettings = RenormSettings(),
    ) -> None:
        super().__init__()
        self.settings = settings
        shape = (*lead_shape, 1, width)
        self.weight = nn.Parameter(torch.ones(shape))
        self.bias = nn.Parameter(torch.zeros(shape))
        self.register_buffer("running_mean", torch.zeros(shape))
        self.register_buffer("running_var", torch.ones(shape))
        self.register_buffer(
            "calls", torch.zeros((), dtype=torch.long)
        )  # training-mode calls so far

    def forward(self, x: torch.Tensor, detach_params: bool = False) -> torch.Tensor:
        """`detach_params`: gradients reach x only (the policy objective through eval-mode
        critics)."""
        s = self.settings
        x = x.float()
        weight, bias = (
            (self.weight.detach(), self.bias.detach())
            if detach_params
            else (self.weight, self.bias)
        )
        if not self.training:
            return _normalize(x, self.running_mean, self.running_var, weight, bias, s.eps)
        batch_var, batch_mean = torch.var_mean(x, dim=-2, correction=0, keepdim=True)
        with torch.no_grad():
            running_std = (self.running_var + s.eps).sqrt()
            r = ((batch_var + s.eps).sqrt() / running_std).clamp(1.0 / s.r_max, s.r_max)
            d = ((batch_mean - self.running_mean) / running_std).clamp(-s.d_max, s.d_max)
            warmed_up = (self.calls >= s.warmup).float()  # 0 during the warm-up, then 1
        renorm_mean = batch_mean - d * batch_var.sqrt() / r
        renorm_var = batch_var / r**2
        mean = warmed_up * renorm_mean + (1.0 - warmed_up) * batch_mean
        var = warmed_up * renorm_var + (1.0 - warmed_up) * batch_var
        y = _normalize(x, mean, var, weight, bias, s.eps)
        with torch.no_grad():
            self.running_mean.copy_(
                s.momentum * self.running_mean + (1.0 - s.momentum) * batch_mean
            )
            self.running_var.copy_(s.momentum * self.running_var + (1.0 - s.momentum) * batch_var)
            self.calls.add_(1)
        return y

    def extra_repr(self) -> str:
        return f"{tuple(self.weight.shape)}, {self.settings}"


def _normalize(x, mean, var, weight, bias, eps: float) -> torch.Tensor:
    """(x - mean) / sqrt(var + eps) * weight + bias, as one multiply-add over x (scale and shift are
    [.., 1, F])."""
    scale = weight * torch.rsqrt(var + eps)
    return torch.addcmul(bias - mean * scale, x, scale)


def renorm_layers(module: nn.Module) -> list[BatchRenorm]:
    return [m for m in module.modules() if isinstance(m, BatchRenorm)]


def renorm_phase(module: nn.Module) -> dict:
    """Where a network's batch renormalization stands: training-mode calls of its layers and the
    phase."""
    layers = renorm_layers(module)
    if not layers:
        return {}
    calls = min(int(layer.calls) for layer in layers)
    warmup = layers[0].settings.warmup
    phase = "renorm" if calls >= warmup else "warm-up (plain batch statistics)"
    return {"calls": calls, "warmup": warmup, "phase": phase}
