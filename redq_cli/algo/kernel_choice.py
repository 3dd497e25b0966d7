"""Which implementation of the update a run's `--kernels` names: the names, where each can run, and
the choice (`auto`: fused wherever it supports the run, else autograd). Torch-free, so the option
check runs before torch loads; algo/make_agent.py builds the one chosen (docs/performance.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

# What can run (KernelChoice.ran).
IMPLEMENTATIONS = ("fused", "autograd", "compiled", "sparse-dropout", "fastest-matmul")
KERNELS = ("auto", *IMPLEMENTATIONS)  # what --kernels accepts


def _reasons(*checks: tuple[bool, str]) -> Optional[str]:
    """The reasons whose condition holds, joined; None when none does."""
    return "; ".join(reason for holds, reason in checks if holds) or None


def fused_unsupported_reason(cfg: Any) -> Optional[str]:
    """Why the fused implementation cannot run this config (a RunConfig), or None where it can."""
    return _reasons(
        (cfg.batch_renorm, "batch renormalization (CrossQ) has no hand-written backward"),
        (
            cfg.dropout > 0 or cfg.layer_norm,
            "critics with dropout or LayerNorm (DroQ) have no hand-written backward",
        ),
        (cfg.compile, "--compile runs the plain autograd ops, which torch.compile fuses itself"),
    )


def compiled_unsupported_reason(cfg: Any) -> Optional[str]:
    return _reasons(
        (cfg.precision != "fp32", "it is tested in fp32 only"),
        (
            cfg.compile,
            "it compiles the whole update itself; --compile is for the autograd implementation",
        ),
    )


def sparse_dropout_unsupported_reason(cfg: Any) -> Optional[str]:
    return _reasons(
        (
            not cfg.dropout > 0,
            "the critics have no dropout (it changes only how DroQ's dropout masks are drawn)",
        ),
        (cfg.compile, "--compile is for the autograd implementation"),
    )


def fastest_matmul_unsupported_reason(cfg: Any) -> Optional[str]:
    return _reasons(
        (cfg.precision != "fp32", "it chooses between the fp32 paths of MKL and oneDNN"),
        (cfg.compile, "--compile is for the autograd implementation"),
    )


def unsupported_reason(name: str, cfg: Any) -> Optional[str]:
    """Why the implementation `name` cannot run this config (a RunConfig), or None where it can."""
    reason = {
        "fused": fused_unsupported_reason,
        "compiled": compiled_unsupported_reason,
        "sparse-dropout": sparse_dropout_unsupported_reason,
        "fastest-matmul": fastest_matmul_unsupported_reason,
    }.get(name)
    return reason(cfg) if reason is not None else None


@dataclass(frozen=True)
class KernelChoice:
    """The implementation a run's update runs on: what was asked, what ran, and why (None when fused
    ran)."""

    asked: str  # cfg.kernels: auto or an implementation's name
    ran: str  # one of IMPLEMENTATIONS
    why: Optional[
        str
    ]  # why this one ran where auto picked it, or it was asked for or kept at resume

    @property
    def fused(self) -> bool:
        return self.ran == "fused"

    def record(self) -> dict[str, Any]:
        return {"asked": self.asked, "ran": self.ran, "why": self.why}


def resolve_kernels(cfg: Any, recorded: Optional[str] = None) -> KernelChoice:
    """What runs: the implementation `cfg.kernels` names, or for `auto` fused wherever it supports
    the config, else autograd; an unsupported name is refused by config.validate before any agent is
    built (here it raises ValueError).

    `recorded` is what the run ran on before (status.json's agent.kernels.ran), given by a plain
    resume (no --kernels): it is kept wherever it supports the config, whatever config.json's
    `kernels` says.
    """
    if recorded in IMPLEMENTATIONS and unsupported_reason(recorded, cfg) is None:
        fresh = resolve_kernels(cfg)
        if fresh.ran == recorded:
            return fresh
        return KernelChoice(cfg.kernels, recorded, "kept from the run's status.json at resume")
    if cfg.kernels not in ("auto", "fused"):
        unsupported = unsupported_reason(cfg.kernels, cfg)
        if unsupported is not None:
            raise ValueError(
                f"--kernels {cfg.kernels} cannot run this configuration: {unsupported}"
            )
        return KernelChoice(cfg.kernels, cfg.kernels, f"asked for with --kernels {cfg.kernels}")
    unsupported = fused_unsupported_reason(cfg)
    if unsupported is None:
        return KernelChoice(cfg.kernels, "fused", None)
    if cfg.kernels == "fused":
        raise ValueError(f"--kernels fused cannot run this configuration: {unsupported}")
    return KernelChoice(cfg.kernels, "autograd", unsupported)
