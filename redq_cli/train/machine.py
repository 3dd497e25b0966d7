"""The machine and thread count a training session ran on, recorded with each session in
status.json, and the process-wide settings a training process applies first.

Training hours mean something only between runs trained alike; `redq plot`
shows these beside its hours.
"""

from __future__ import annotations

import os
import platform
import socket
from typing import Any

import torch

from redq_cli.algo.kernels.speed import keep_freed_memory
from redq_cli.cpu_kind import cpu_kind


def cpu_model() -> str:
    """'Intel(R) Xeon(R) Platinum 8480+' from /proc/cpuinfo on Linux, else what platform knows."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def session_machine() -> dict[str, Any]:
    """Host, CPU model and kind (family and the matrix-product flags: cpu_kind.py), core count and
    torch's thread count (after the trainer has set it)."""
    kind = cpu_kind()
    return {
        "host": socket.gethostname(),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "threads": torch.get_num_threads(),
        "cpu_kind": {
            "label": kind["label"],
            "vendor": kind["vendor"],
            "family": kind["family"],
            "flags": kind["flags"],
        },
    }


def apply_runtime_settings(threads: int) -> None:
    """Settings of the whole process a run trains in: torch's CPU threads (--threads; 0 leaves them
    to the run's thread governor, train/thread_governor.py) and glibc keeping freed tensor memory
    for reuse (kernels/speed.py). Applied by whoever owns the process (a training session,
    `redq bench`, the bench/ scripts), before the trainer or agent is built; the thread count is
    recorded with each session (status.json's `machine`)."""
    if threads:
        torch.set_num_threads(threads)
    keep_freed_memory()
