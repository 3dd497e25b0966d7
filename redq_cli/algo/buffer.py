"""Preallocated float32 replay buffer (a ring), with incremental export for checkpoints.

`added` counts every transition ever stored; transition number t lives at slot
t % capacity. The checkpoint store saves only the transitions added since the
previous checkpoint (`rows(start, stop)`), never the whole buffer again.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from redq_cli.algo.config import ConfigError


@dataclass
class Batch:
    """A minibatch of transitions; every tensor has leading shape [B]."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor  # 1.0 where the episode ended in a terminal state (not a time limit)


def physical_memory_bytes() -> int:
    """This machine's memory (0 where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


TRANSITION_FIELDS = ("obs", "act", "rew", "next_obs", "terminated")


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        need, have = self.nbytes(capacity, obs_dim, act_dim), physical_memory_bytes()
        if have and need > have:  # np.zeros would succeed lazily and the run die hours later
            raise ConfigError(
                f"--buffer-size {capacity} needs {need / 2**30:.1f} GiB for the replay buffer, "
                f"more than this machine's {have / 2**30:.1f} GiB of memory"
            )
        self.capacity = int(capacity)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.data = {
            "obs": np.zeros((capacity, obs_dim), dtype=np.float32),
            "act": np.zeros((capacity, act_dim), dtype=np.float32),
            "rew": np.zeros((capacity,), dtype=np.float32),
            "next_obs": np.zeros((capacity, obs_dim), dtype=np.float32),
            "terminated": np.zeros((capacity,), dtype=np.float32),
        }
        self.added = 0

    @staticmethod
    def nbytes(capacity: int, obs_dim: int, act_dim: int) -> int:
        """Memory of the preallocated arrays (float32: obs, act, rew, next_obs, terminated)."""
        return 4 * int(capacity) * (2 * obs_dim + act_dim + 2)

    @property
    def size(self) -> int:
        return min(self.added, self.capacity)

    def __len__(self) -> int:
        return self.size

    def add(self, obs, act, rew: float, next_obs, terminated: bool) -> None:
        slot = self.added % self.capacity
        self.data["obs"][slot] = obs
        self.data["act"][slot] = act
        self.data["rew"][slot] = rew
        self.data["next_obs"][slot] = next_obs
        self.data["terminated"][slot] = float(terminated)
        self.added += 1

    def sample(
        self, rng: np.random.Generator, n_batches: int, batch_size: int, device: torch.device
    ) -> list[Batch]:
        """`n_batches` independent uniform minibatches, drawn with one index call and one copy."""
        idx = rng.integers(0, self.size, size=n_batches * batch_size)
        tensors = {
            k: torch.from_numpy(v[idx]).to(device, non_blocking=True) for k, v in self.data.items()
        }
        shaped = {k: t.view(n_batches, batch_size, *t.shape[1:]) for k, t in tensors.items()}
        return [Batch(**{k: shaped[k][g] for k in TRANSITION_FIELDS}) for g in range(n_batches)]

    # ------------------------------------------------------------------ checkpoint support
    def rows(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Transitions number start..stop-1 (all still resident), in order."""
        if not (self.added - self.capacity <= start <= stop <= self.added):
            raise ValueError(f"rows {start}..{stop} are not resident (added={self.added})")
        slots = np.arange(start, stop) % self.capacity
        return {k: v[slots] for k, v in self.data.items()}

    def put_rows(self, start: int, rows: dict[str, np.ndarray]) -> None:
        """Inverse of `rows`: write transitions number start.. into their slots."""
        count = len(rows["rew"])
        slots = np.arange(start, start + count) % self.capacity
        for k in TRANSITION_FIELDS:
            self.data[k][slots] = rows[k]
        self.added = max(self.added, start + count)
