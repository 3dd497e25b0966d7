"""Plumbing for the update's speed levers, kept out of algo/updates/ so that it reads like
Algorithm 1: `compiled` (torch.compile, and CUDA graphs with REDQ_CUDA_GRAPHS=1) and
`keep_freed_memory` (glibc keeps freed tensor memory mapped). docs/performance.md says what each
does and what it gained.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import shutil
import sys
from typing import Callable

import torch

from redq_cli.algo.config import ConfigError

CUDA_GRAPHS_ENV = "REDQ_CUDA_GRAPHS"
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters
_MALLOC_TUNED = False


def keep_freed_memory() -> bool:
    """Let glibc reuse freed tensor memory instead of unmapping it (Linux/glibc only;
    idempotent)."""
    global _MALLOC_TUNED
    if _MALLOC_TUNED or not sys.platform.startswith("linux"):
        return _MALLOC_TUNED
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl or another libc: leave it alone
        return False
    # 32 MiB is glibc's largest mmap threshold; the replay buffer's big arrays stay mmapped.
    ok = mallopt(_M_MMAP_THRESHOLD, 32 * 1024 * 1024) == 1
    ok = mallopt(_M_TRIM_THRESHOLD, 1024 * 1024 * 1024) == 1 and ok
    _MALLOC_TUNED = ok
    return ok


def cuda_graphs_requested(device: torch.device) -> bool:
    return device.type == "cuda" and os.environ.get(CUDA_GRAPHS_ENV, "") == "1"


def compiler_missing_reason(device: torch.device) -> str | None:
    """Why torch.compile cannot work here, or None. On CPU inductor builds C++ with the system
    compiler."""
    if device.type != "cpu":
        return None
    candidates = [os.environ.get("CXX", ""), "g++", "clang++", "c++"]
    if not any(name and shutil.which(name) for name in candidates):
        return (
            "--compile on CPU needs a C++ compiler (g++ or clang++) on PATH; install one or drop"
            " --compile"
        )
    return None


def compiled(fn: Callable, device: torch.device) -> Callable:
    """`fn` through torch.compile (and CUDA graphs where asked for); fn returns a tuple of
    tensors."""
    reason = compiler_missing_reason(device)
    if reason:
        raise ConfigError(reason)
    import torch._inductor.config as inductor_config  # loads the compiler stack: only for --compile

    inductor_config.fallback_random = True  # eager's random numbers: same stream as an eager run
    if not cuda_graphs_requested(device):
        return torch.compile(fn, dynamic=False)
    graphed = torch.compile(fn, mode="reduce-overhead", dynamic=False)

    def replay(*args):
        # earlier outputs of the graph tree may be overwritten now
        torch.compiler.cudagraph_mark_step_begin()
        return tuple(
            out.clone() for out in graphed(*args)
        )  # so keep copies (clone passes gradients on)

    return replay
