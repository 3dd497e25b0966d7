"""`--kernels sparse-dropout`: DroQ's dropout masks drawn as the positions of the dropped units
(geometric gaps), the same law as F.dropout's masks from about p as many random numbers, and
F.dropout's arithmetic given the mask. Runs differ from autograd's draw for draw. The maths:
docs/performance.md, "How each implementation computes".
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from redq_cli.algo.kernels import KernelChoice
from redq_cli.algo.nets import CriticEnsemble
from redq_cli.algo.updates.parts import Implementation, plain_parts


def dropped_positions(
    numel: int,
    p: float,
    generator: Optional[torch.Generator] = None,
    device: Optional[torch.device] = None,
    chunk: Optional[int] = None,
) -> torch.Tensor:
    """Flat indices in [0, numel) of a Bernoulli(p) mask's successes, ascending (int64).

    Gaps are drawn `chunk` at a time (by default enough for the whole mask but about once in 10^9)
    until their sum passes the mask's end.
    """
    log_keep = math.log1p(-p)
    expected = numel * p
    chunk = chunk or int(expected + 6.0 * math.sqrt(expected) + 16)
    pieces, start = [], 0
    while True:
        u = torch.rand(chunk, dtype=torch.float64, generator=generator, device=device)
        gaps = torch.floor(torch.log1p(-u) / log_keep).to(torch.int64) + 1
        positions = start - 1 + torch.cumsum(gaps, 0)
        last = int(positions[-1])
        if last >= numel:  # the mask ends inside this draw
            pieces.append(positions[positions < numel])
            return torch.cat(pieces) if len(pieces) > 1 else pieces[0]
        pieces.append(positions)
        start = last + 1


class ZeroAtPositions(torch.autograd.Function):
    """y = x * scale with y's flat `positions` set to 0; the same for the gradient (dropout given
    its mask)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, positions: torch.Tensor, scale: float) -> torch.Tensor:
        ctx.save_for_backward(positions)
        ctx.scale = scale
        y = (x * scale).contiguous()
        return y.view(-1).index_fill_(0, positions, 0.0).view(x.shape)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (positions,) = ctx.saved_tensors
        g = (grad * ctx.scale).contiguous()
        return g.view(-1).index_fill_(0, positions, 0.0).view(grad.shape), None, None


def keep_scale(p: float) -> float:
    """1 / (1 - p) rounded as F.dropout rounds it (1.0 / (1 - p) in float32), so kept units match it
    exactly."""
    return float(torch.ones((), dtype=torch.float32).div_(1.0 - p))


class SparseDropoutEnsemble(CriticEnsemble):
    """nets.CriticEnsemble whose dropout masks are drawn as dropped positions (module docstring)."""

    generator: Optional[torch.Generator] = None  # None: torch's global stream

    def drop(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return x
        positions = dropped_positions(x.numel(), self.dropout, self.generator, x.device)
        return ZeroAtPositions.apply(x, positions, keep_scale(self.dropout))


def describe(cfg, choice: KernelChoice) -> str:
    return (
        f"sparse-dropout: autograd with dropout masks drawn as dropped positions "
        f"(kernels/sparse_dropout.py); {choice.why}"
    )


# The plain update (updates/redq.py) on SparseDropoutEnsemble critics: only the masks' draws differ.
SPARSE_DROPOUT = Implementation("sparse-dropout", SparseDropoutEnsemble, plain_parts, describe)
