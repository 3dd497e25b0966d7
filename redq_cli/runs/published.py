"""A published policy: the final policy of a finished run, kept without its checkpoints.

A study's record of a finished run (`redq records save`) keeps the run's
config, status and CSVs and, instead of its checkpoints (megabytes of
critics, optimizer states and replay buffer), only what playing the policy
needs:

  policy.pt    {"policy": the policy network's state dict, "log_alpha": tensor}, tensors only
               (read with torch.load(weights_only=True))
  policy.json  {"format", "step", "episode", "checkpoint", "sha256", "bytes"}: where it came from
               and the checksum policy.pt must match

So `redq eval`, `render`, `watch` and `api.load_policy` work on a committed
record (analysis/policy.py reads it when a run has no checkpoint). Both
files are written atomically, policy.json last, so a reader never sees a
policy.json without its policy.pt.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from redq_cli.checks import is_integer
from redq_cli.errors import CheckpointCorrupt, RunError
from redq_cli.runs.durable import write_atomic, write_json_atomic
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.reading import read_json, regular_file

PUBLISHED_FORMAT = 1
POLICY_FILE, POLICY_META = "policy.pt", "policy.json"
MAX_POLICY_BYTES = 256 * 2**20  # a policy network is hundreds of KB; more is not a policy


@dataclass(frozen=True)
class PublishedPolicy:
    """policy.json of a record, checked: the weights' step and episode, and the checksum of
    policy.pt."""

    step: int
    episode: int
    checkpoint: str  # the checkpoint folder the weights were taken from, e.g. step-0000100000
    sha256: str
    path: Path  # policy.pt


def has_published_policy(run_dir: Path) -> bool:
    return RunPaths(run_dir).file(POLICY_META).is_file()


def publish_policy(
    run_dir: Path, agent_state: dict[str, Any], step: int, episode: int, checkpoint: str
) -> Path:
    """Write policy.pt and policy.json into `run_dir` from a checkpoint's agent state; the path of
    policy.pt."""
    paths = RunPaths(run_dir)
    buf = io.BytesIO()
    torch.save(
        {"policy": agent_state["policy"], "log_alpha": torch.as_tensor(agent_state["log_alpha"])},
        buf,
    )
    data = buf.getvalue()
    target = paths.not_a_link(paths.file(POLICY_FILE))
    write_atomic(target, data)
    write_json_atomic(
        paths.not_a_link(paths.file(POLICY_META)),
        {
            "format": PUBLISHED_FORMAT,
            "step": int(step),
            "episode": int(episode),
            "checkpoint": checkpoint,
            "sha256": hashlib.sha256(data).hexdigest(),
            "bytes": len(data),
        },
    )
    return target


def read_published_meta(run_dir: Path) -> PublishedPolicy:
    """policy.json, checked; CheckpointCorrupt when damaged, RunError when absent or from a newer
    version."""
    paths = RunPaths(run_dir)
    meta_file = paths.not_a_link(paths.file(POLICY_META))
    meta = read_json(meta_file)
    if not isinstance(meta, dict):
        raise CheckpointCorrupt(f"{meta_file} is not a JSON object")
    version = meta.get("format")
    if is_integer(version) and version > PUBLISHED_FORMAT:
        raise RunError(
            f"{meta_file} is format {version}, newer than this version of redq-cli reads "
            f"({PUBLISHED_FORMAT}); upgrade redq-cli"
        )
    ints = [meta.get(k) for k in ("step", "episode")]
    if (
        version != PUBLISHED_FORMAT
        or not all(is_integer(v) and v >= 0 for v in ints)
        or not isinstance(meta.get("sha256"), str)
        or not isinstance(meta.get("checkpoint"), str)
    ):
        raise CheckpointCorrupt(
            f"{meta_file} is not a published-policy record (format, step, episode, "
            "checkpoint, sha256)"
        )
    return PublishedPolicy(
        ints[0],
        ints[1],
        meta["checkpoint"],
        meta["sha256"],
        paths.not_a_link(paths.file(POLICY_FILE)),
    )


def load_published_state(run_dir: Path) -> tuple[PublishedPolicy, dict[str, Any]]:
    """(policy.json, {"policy": state dict, "log_alpha": tensor}) after checking policy.pt's
    checksum."""
    meta = read_published_meta(run_dir)
    try:
        data = regular_file(meta.path, MAX_POLICY_BYTES).read_bytes()
    except FileNotFoundError:
        raise CheckpointCorrupt(f"{meta.path} is missing (policy.json names it)") from None
    if hashlib.sha256(data).hexdigest() != meta.sha256:
        raise CheckpointCorrupt(f"{meta.path} does not match the checksum in policy.json")
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any failure to unpack is damage
        raise CheckpointCorrupt(f"{meta.path} is unreadable ({type(exc).__name__})") from None
    if (
        not isinstance(state, dict)
        or not isinstance(state.get("policy"), dict)
        or "log_alpha" not in state
    ):
        raise CheckpointCorrupt(f"{meta.path} holds no policy state")
    return meta, state
