"""`records restore`'s half of sweep/replay_carry.py: each replay file back into the buffer segment
it came from, every episode's rows checked against its digest before anything is written.

A file that is not a replay file of its transitions (its arrays, their shapes and types, the rows
its episodes add up to) or an episode whose replay differs from its digest raises NotRebuilt, and
the restore refuses the record by name: a resume never trains on another buffer than the one
carried.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from redq_cli.algo.buffer import TRANSITION_FIELDS
from redq_cli.algo.envs import ActionScaler, make_env
from redq_cli.errors import describe
from redq_cli.runs.paths import segment_range
from redq_cli.runs.reading import run_config_record
from redq_cli.runs.segments import npz_bytes
from redq_cli.sweep.replay_carry import HEAD_FIELDS, KEYS, VERSION, NotRebuilt, segment_of
from redq_cli.train.episode_seeds import SEED_BOUND
from redq_cli.train.transition_replay import EpisodeEndedEarly, replay_rows, rows_digest

Say = Callable[[str], None]


def _arrays(data: bytes, where: str) -> dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except Exception as exc:  # noqa: BLE001 - numpy raises many types for a bad file
        raise NotRebuilt(f"{where} is not a plain npz ({type(exc).__name__})") from None


def _problem(a: dict[str, np.ndarray], count: int, obs_dim: int, act_dim: int) -> Optional[str]:
    """What makes `a` no replay file of `count` transitions of this env, or None."""
    if set(a) != KEYS:
        return f"its arrays are {sorted(a)}"
    if a["version"].shape != () or a["version"].dtype != np.int64 or a["version"] != VERSION:
        return f"version {a['version']!r}, where this redq-cli reads {VERSION}"
    m, head, lead = (
        a[k].shape[0] if a[k].ndim else -1 for k in ("seeds", "head_rew", "lead_actions")
    )
    shapes = {
        "act": ((count, act_dim), np.float32),
        "seeds": ((m,), np.int64),
        "lengths": ((m,), np.int64),
        "lead_actions": ((lead, act_dim), np.float32),
        "digests": ((m, 32), np.uint8),
        "head_obs": ((head, obs_dim), np.float32),
        "head_rew": ((head,), np.float32),
        "head_next_obs": ((head, obs_dim), np.float32),
        "head_terminated": ((head,), np.float32),
    }
    for key, (shape, dtype) in shapes.items():
        if a[key].shape != shape or a[key].dtype != dtype:
            return (
                f"{key} is {a[key].dtype}{list(a[key].shape)}, not {np.dtype(dtype)}{list(shape)}"
            )
    if m and (a["lengths"].min() < 1 or a["seeds"].min() < 0 or a["seeds"].max() >= SEED_BOUND):
        return "an episode has no rows or a seed out of range"
    if head + int(a["lengths"].sum()) != count:
        return f"its episodes and head hold {head + int(a['lengths'].sum())} rows"
    if lead and (head or not m):
        return "it has actions before its first episode but no episode they lead"
    if not (np.isfinite(a["act"]).all() and np.isfinite(a["lead_actions"]).all()):
        return "an action is not a finite number"
    return None


def _rebuild(data: bytes, segment: str, where: str, env, scaler: ActionScaler) -> bytes:
    """The segment a replay file rebuilds, as the store writes it; NotRebuilt if any episode's
    rows differ from their digest."""
    start, stop = segment_range(segment)
    a = _arrays(data, where)
    problem = _problem(a, stop - start, env.observation_space.shape[0], env.action_space.shape[0])
    if problem:
        raise NotRebuilt(
            f"{where} is not a replay file of transitions {start}..{stop - 1} ({problem})"
        )
    head = len(a["head_rew"])
    rows = {
        "act": a["act"],
        **{f: np.zeros((stop - start, *a[f"head_{f}"].shape[1:]), np.float32) for f in HEAD_FIELDS},
    }
    for f in HEAD_FIELDS:
        rows[f][:head] = a[f"head_{f}"]
    at = head
    for i, (seed, length) in enumerate(zip(a["seeds"].tolist(), a["lengths"].tolist())):
        before = a["lead_actions"] if i == 0 else a["act"][:0]
        try:
            replayed = replay_rows(
                env, scaler, seed, np.concatenate([before, a["act"][at : at + length]]), len(before)
            )
            why = (
                None
                if rows_digest(replayed) == a["digests"][i].tobytes()
                else "its rows differ from their sha256"
            )
        except EpisodeEndedEarly as exc:
            why = str(exc)
        except Exception as exc:  # noqa: BLE001 - an env that fails on these actions: no rebuild
            why = f"the env failed ({describe(exc)})"
        if why is not None:
            raise NotRebuilt(
                f"replaying the episode of seed {seed} at transitions "
                f"{start + at}..{start + at + length - 1} ({where}) does not give "
                f"the carried buffer: {why}; a resume would train on another buffer"
            )
        for f in HEAD_FIELDS:
            rows[f][at : at + length] = replayed[f]
        at += length
    return npz_bytes({f: rows[f] for f in TRANSITION_FIELDS})


def rebuilt_buffer(files: dict[str, bytes], record: Path, say: Say) -> dict[str, bytes]:
    """A record's files with each replay file replaced by the buffer segment it rebuilds (a record
    of the full format comes back unchanged); NotRebuilt when any does not rebuild exactly."""
    replays = [rel for rel in files if rel.startswith("checkpoints/buffer/replay-")]
    if not replays:
        return files
    cfg = run_config_record(record)[1]
    segments = {rel: segment_of(rel.rsplit("/", 1)[1]) for rel in replays}
    count = sum(stop - start for start, stop in map(segment_range, segments.values()))
    say(
        f"rebuilding {record.name}'s replay buffer: replaying {count:,} transitions of {cfg.env_id}"
    )
    env = make_env(cfg.env_id, cfg.env_kwargs)
    try:
        scaler = ActionScaler(env.action_space)
        rebuilt = {rel: data for rel, data in files.items() if rel not in replays}
        for rel, segment in segments.items():
            where = f"{record.name}/{rel}"
            rebuilt[f"checkpoints/buffer/{segment}"] = _rebuild(
                files[rel], segment, where, env, scaler
            )
        return rebuilt
    finally:
        env.close()


__all__ = ["NotRebuilt", "rebuilt_buffer"]
