"""Which torch device a run trains or plays on: `--device auto|cpu|cuda|cuda:<index>`."""

from __future__ import annotations

import torch

from redq_cli.errors import ConfigError, first_line


def pick_device(name: str) -> torch.device:
    """'auto' -> CUDA when present, else CPU; asking for CUDA without one is a usage error (exit
    2)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(
            f"--device {name} was asked for but no CUDA device is available on this machine"
        )
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as exc:
        raise ConfigError(
            f"--device must be auto, cpu, cuda or cuda:<index>, got {name!r} ({first_line(exc)})"
        ) from None
    if (
        device.type == "cuda"
        and device.index is not None
        and device.index >= torch.cuda.device_count()
    ):
        raise ConfigError(
            f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)"
        )
    return device
