"""Every random stream a training run draws from, seeded once and saved in each checkpoint.

Python's `random` and the trainer's numpy Generator (random actions,
minibatches, episode seeds) go into meta.json as JSON; torch's CPU generator
(network initialisation, policy samples, target subsets) and, when present,
each CUDA generator go into state.pt as tensors. Restoring all of them is what
makes a resumed run continue bit for bit.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

from redq_cli.errors import CheckpointCorrupt


def seed_streams(seed: int) -> np.random.Generator:
    """Seed python's and torch's global generators; the trainer's own numpy Generator, seeded the
    same."""
    random.seed(seed)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def json_states(rng: np.random.Generator) -> dict[str, Any]:
    """meta.json's `numpy_rng` and `python_rng`."""
    version, internal, gauss = random.getstate()
    return {"numpy_rng": rng.bit_generator.state, "python_rng": [version, list(internal), gauss]}


def tensor_states() -> dict[str, Any]:
    """state.pt's `torch_rng` and, on a machine with CUDA, `cuda_rng`."""
    tensors = {"torch_rng": torch.get_rng_state()}
    if torch.cuda.is_available():
        tensors["cuda_rng"] = torch.cuda.get_rng_state_all()
    return tensors


def check_tensor_states(tensors: dict[str, Any], source: str) -> None:
    if not isinstance(tensors.get("torch_rng"), torch.Tensor):
        raise CheckpointCorrupt(f"{source} has no torch_rng")


def restore_streams(
    rng: np.random.Generator, numpy_rng: dict[str, Any], python_rng: list, tensors: dict[str, Any]
) -> None:
    """Put every stream back as `json_states` and `tensor_states` recorded it (CUDA only where there
    is one)."""
    torch.set_rng_state(tensors["torch_rng"].cpu())
    if "cuda_rng" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in tensors["cuda_rng"]])
    rng.bit_generator.state = numpy_rng
    version, internal, gauss = python_rng
    random.setstate((version, tuple(internal), gauss))
