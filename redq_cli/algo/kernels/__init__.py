"""The update's faster implementations (hand-written kernels, a compiled whole update, sparse
dropout masks, the fastest matrix products), one chosen by `--kernels` in algo/kernel_choice.py
and built by algo/make_agent.py; docs/performance.md says what each does and measured."""

from redq_cli.algo.kernel_choice import (
    IMPLEMENTATIONS,
    KERNELS,
    KernelChoice,
    fused_unsupported_reason,
    resolve_kernels,
    unsupported_reason,
)

__all__ = [
    "IMPLEMENTATIONS",
    "KERNELS",
    "KernelChoice",
    "fused_unsupported_reason",
    "resolve_kernels",
    "unsupported_reason",
]
