"""`--kernels sparse-dropout`: DroQ's dropout masks drawn as the positions of the dropped units.

DroQ drops each hidden unit of each critic with probability p = 0.01. The reference (nets.py, through
F.dropout) draws one Bernoulli number per unit: 2 critics x 256 samples x 256 units x 2 layers per pass,
five passes per critic step (target, online, and the policy step's), about 10 million draws per env step
at G = 20, and on a CPU a draw costs as much as tens of multiply-adds (docs/performance.md has the
profile). This implementation draws only where the units are dropped: in a row of independent
Bernoulli(p) trials the gaps between successes are independent Geometric(p) numbers, so

    gap = floor(log(1 - u) / log(1 - p)) + 1,   u ~ U[0, 1) in float64,
    dropped positions = cumulative sums of the gaps - 1, those below the mask's size,

is a mask with the same law as the reference's (each unit dropped with probability p, independently)
from about p as many random numbers (tests/test_sparse_dropout.py checks the rate and the gaps'
law). The layer then scales by 1 / (1 - p) and zeroes those positions, forward and backward, which is
F.dropout's arithmetic (the same float32 scale) given the same mask.

Random numbers come from torch's global generator (saved in checkpoints, so a resume continues the
stream) unless a test sets `SparseDropoutEnsemble.generator`. The stream is consumed differently from
the reference, so runs differ from autograd's draw for draw; the tests compare the two given the same masks.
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

    Gaps are drawn `chunk` at a time (by default enough for the whole mask but about once in 10^9) until
    their sum passes the mask's end.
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
    """y = x * scale with y's flat `positions` set to 0; the same for the gradient (dropout given its mask)."""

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
    """1 / (1 - p) rounded as F.dropout rounds it (1.0 / (1 - p) in float32), so kept units match it exactly."""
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
