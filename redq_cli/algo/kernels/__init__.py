"""The update's other implementations (hand-written kernels, a compiled whole update, sparse dropout
masks), one chosen once per run by `--kernels`.

The update a reader reads is algo/updates/ (redq.py, crossq.py) on algo/nets.py: plain autograd
over the batched ensemble. Each implementation here is an `Implementation` (updates/parts.py) that
names its critics' class and wraps or replaces named parts of that update (its critic step, its
policy step, the policy's no-gradient distribution); algo/make_agent.py picks one by the name
`resolve_kernels` returns, once, when it builds the agent, and nothing inside a model branches on
it afterwards. This module imports none of them: only the names and the checks.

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

Three more implementations are opt-in by name (none is what `auto` picks: see
docs/performance.md for why and what they measured):

- `--kernels compiled` (compiled_update.py): one environment step's whole update as two torch.compile'd
  programs, the written-out Adam and polyak inside; the same random draws in the same order as autograd
  (SAC, REDQ, DroQ and CrossQ, whose renorm buffers the programs update as the reference does; not bf16,
  not with --compile, which compiles the autograd one);
- `--kernels sparse-dropout` (sparse_dropout.py, DroQ only): the autograd update whose critics draw each
  dropout mask as the positions of its dropped units (geometric gaps: the same Bernoulli(p) masks in law,
  about p as many random numbers); it consumes the random stream differently, so its numbers differ
  from autograd's draw for draw (tests compare it given the same masks).
- `--kernels fastest-matmul` (fastest_matmul.py, matmul_path.py; every preset, fp32): the
  autograd update whose networks run each matrix-product shape on oneDNN or MKL, whichever a
  short measurement found faster on this CPU kind (cached in the user's cache folder); other
  rounding where oneDNN runs.

`--kernels auto` (the default) runs the fused implementation wherever it
supports the run and the autograd one elsewhere; `unsupported_reason`
says where an implementation cannot run: fused not with DroQ's dropout and LayerNorm critics, CrossQ's
batch renormalization (no hand-written backward for either) or `--compile`
(torch.compile fuses the plain ops itself). Asking by name for one that cannot run is a usage error.
What ran, and why, is recorded in the agent's summary (status.json and every
checkpoint's meta); config.json keeps what was asked. A plain `redq resume`
keeps the implementation status.json records (`recorded` below), so a later change of what `auto`
picks never switches a run's implementation halfway; an explicit `--kernels` overrides it.

This module imports no torch: the option check runs before torch loads.
"""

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
    """The implementation a run's update runs on: what was asked, what ran, and why (None when fused ran)."""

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
    """What runs: the implementation `cfg.kernels` names, or for `auto` fused wherever it supports the
    config, else autograd; an unsupported name is refused by config.validate before any agent is built
    (here it raises ValueError).

    `recorded` is what the run ran on before (status.json's agent.kernels.ran), given by a plain resume
    (no --kernels): it is kept wherever it supports the config, whatever config.json's `kernels` says.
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
