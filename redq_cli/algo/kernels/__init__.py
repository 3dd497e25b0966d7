"""The update's second implementation: hand-written kernels, chosen once per run by `--kernels`.

The reference implementation is algo/agent.py's `AutogradUpdate` with
algo/nets.py: plain autograd over the batched ensemble (stacked parameters,
one `baddbmm` per layer), the policy always through its modules. This
package holds the other one, `fused_update.FusedUpdate`, and the speed
plumbing around both; algo/make_agent.py picks one of them by the name
`resolve_kernels` returns, once, when it builds the agent, and nothing inside
a model branches on it afterwards.

The fused implementation (`--kernels fused`) changes how the same numbers
are computed, not what is computed (tests/test_kernels.py runs both from the
same seed and compares losses, gradients and weights):

- ensemble_mlp.py: the critic ensemble's ReLU MLP with a hand-written
  backward, one pass per step and no autocast casts in between;
- policy_gradient.py: the policy objective's gradient written out (fp32;
  under bf16 the policy step stays on autograd);
- fused_nets.py: the ensemble module that runs ensemble_mlp.py, and the
  policy trunk for acting and for the targets' next actions without
  autograd (explicit casts, sign-bit ReLU);
- fused_update.py: the implementation that puts those together;
- speed.py, used by both implementations: fused Adam, `torch.compile` and
  its CUDA-graph wrapper, and the glibc setting (`keep_freed_memory`) that
  the training session applies to its process.

`--kernels auto` (the default) runs the fused implementation wherever it
supports the run and the autograd one elsewhere; `fused_unsupported_reason`
says where it does not: DroQ's dropout and LayerNorm critics, CrossQ's batch
renormalization (no hand-written backward for either) and `--compile`
(torch.compile fuses the plain ops itself). Asking for `fused` there is a
usage error. What ran, and why, is recorded in the agent's summary
(status.json and every checkpoint's meta); config.json keeps what was asked.

This module imports no torch: the option check runs before torch loads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

KERNELS = ("auto", "fused", "autograd")


def fused_unsupported_reason(cfg: Any) -> Optional[str]:
    """Why the fused implementation cannot run this config (a RunConfig), or None where it can."""
    reasons = []
    if cfg.batch_renorm:
        reasons.append("batch renormalization (CrossQ) has no hand-written backward")
    if cfg.dropout > 0 or cfg.layer_norm:
        reasons.append("critics with dropout or LayerNorm (DroQ) have no hand-written backward")
    if cfg.compile:
        reasons.append("--compile runs the plain autograd ops, which torch.compile fuses itself")
    return "; ".join(reasons) or None


@dataclass(frozen=True)
class KernelChoice:
    """The implementation a run's update runs on: what was asked, what ran, and why it is autograd."""

    asked: str  # cfg.kernels: auto, fused or autograd
    ran: str  # fused or autograd
    why: Optional[str]  # why autograd ran (None when fused ran)

    @property
    def fused(self) -> bool:
        return self.ran == "fused"

    def record(self) -> dict[str, Any]:
        return {"asked": self.asked, "ran": self.ran, "why": self.why}


def resolve_kernels(cfg: Any) -> KernelChoice:
    """`auto` resolved: fused wherever it supports the config. `fused` where it cannot is refused by
    config.validate before any agent is built; here it raises ValueError."""
    unsupported = fused_unsupported_reason(cfg)
    if cfg.kernels == "autograd":
        return KernelChoice(cfg.kernels, "autograd", "asked for with --kernels autograd")
    if unsupported is None:
        return KernelChoice(cfg.kernels, "fused", None)
    if cfg.kernels == "fused":
        raise ValueError(f"--kernels fused cannot run this configuration: {unsupported}")
    return KernelChoice(cfg.kernels, "autograd", unsupported)
