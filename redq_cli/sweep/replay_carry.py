"""A carried run's replay buffer kept as its actions and reset seeds, rebuilt by replay on restore.

A buffer segment holds 4 bytes a number of obs, act, rew, next_obs and terminated: 216 bytes a
BipedalWalker transition. All but the actions follow from each episode's reset seed and actions
(train/transition_replay.py), and the seeds from the run's own records (train/episode_seeds.py). So
a carry (sweep/record_files.py) keeps each segment `seg-<start>-<stop>-<hex>.npz` it would copy as
`checkpoints/buffer/replay-<start>-<stop>-<hex>.npz` instead, plain arrays for its transitions
start..stop-1:

  version        1
  act            (n, |A|) float32: the stored actions, exactly
  seeds          (m,) int64: the reset seed of each episode with rows here, in order
  lengths        (m,) int64: how many of the rows each has here
  lead_actions   (k, |A|) float32: the first episode's actions before `start`, when it began in an
                 earlier segment: stepped through, not kept, so that every file rebuilds on its own
  digests        (m, 32) uint8: sha256 of each episode's rows here (transition_replay.rows_digest)
  head_obs, head_rew, head_next_obs, head_terminated: the first `head` rows as stored, where an
                 episode began before every transition the checkpoint keeps (a ring buffer that
                 wrapped): no seed replays it. Usually empty; head + sum(lengths) = n.

A carry keeps a segment this way only when replaying it here gives the stored rows byte for byte;
otherwise (the seeds cannot be recovered, an episode replays differently: a run trained before
BipedalWalker's fresh world per episode) the segment is copied as stored, and the save says why.
Each file stands alone, so a later carry of the run reuses it unchanged, as it does a segment.

`records restore` replays every file into the segment it came from (sweep/replay_rebuild.py,
written as the store writes one, runs/segments.py) and checks each episode's rows against its
digest before anything is written. One that differs (another CPU kind or Box2D build can step
differently) refuses the whole record in one line: a resume never trains on another buffer than
the one carried.
"""

from __future__ import annotations

import io
import re
from bisect import bisect_right
from pathlib import Path

import numpy as np

from redq_cli.algo.buffer import TRANSITION_FIELDS
from redq_cli.algo.envs import ActionScaler, make_env
from redq_cli.errors import RunError, describe
from redq_cli.runs.csv_logs import read_csv_rows
from redq_cli.runs.paths import RunPaths, segment_range
from redq_cli.runs.reading import regular_file, run_config_record
from redq_cli.runs.store import CheckpointStore
from redq_cli.train.episode_seeds import SeedsNotRecovered, recover_episode_seeds
from redq_cli.train.transition_replay import replay_rows, rows_digest, same_rows

VERSION = 1
REPLAY_RE = re.compile(r"replay-(\d{12})-(\d{12})-([0-9a-f]{6})\.npz")
HEAD_FIELDS = ("obs", "rew", "next_obs", "terminated")  # the head's actions are in `act`
KEYS = {
    "version",
    "act",
    "seeds",
    "lengths",
    "lead_actions",
    "digests",
    *(f"head_{f}" for f in HEAD_FIELDS),
}


class NotRebuilt(RunError):
    """A replay file that is not one, or whose replay differs from its digests: the record is
    refused."""


def replay_name(segment: str) -> str:
    """seg-<start>-<stop>-<hex>.npz -> replay-<start>-<stop>-<hex>.npz"""
    return "replay-" + segment.removeprefix("seg-")


def segment_of(replay: str) -> str:
    """replay-<start>-<stop>-<hex>.npz -> the segment it rebuilds; NotRebuilt for another name."""
    match = REPLAY_RE.fullmatch(replay)
    if match is None:
        raise NotRebuilt(
            f"{replay!r} is not a replay file name (replay-<12 digits>-<12 digits>-<hex>.npz)"
        )
    return f"seg-{match[1]}-{match[2]}-{match[3]}.npz"


class _Episodes:
    """Where each episode of a run began (transition numbers), its seed, and the step it is at."""

    def __init__(self, starts: list[int], seeds: list[int], step: int) -> None:
        self.starts, self.seeds, self.step = starts, seeds, step

    def overlapping(self, start: int, stop: int) -> list[tuple[int, int, int]]:
        """(seed, first transition, end) of each episode with transitions in start..stop-1."""
        first = bisect_right(self.starts, start) - 1
        found = []
        for i in range(first, len(self.starts)):
            begin = self.starts[i]
            if begin >= stop:
                break
            end = self.starts[i + 1] if i + 1 < len(self.starts) else self.step
            found.append((self.seeds[i], begin, end))
        return found


def _run_episodes(run: Path, cfg, meta, act_dim: int) -> _Episodes:
    """Every episode of `run` up to its checkpoint (`meta`, a CheckpointMeta), with its seed."""
    rows = read_csv_rows(RunPaths(run).episodes_csv, warn=lambda text: None)
    try:
        ends = [int(row["step"]) for row in rows]
    except (KeyError, TypeError, ValueError):
        raise SeedsNotRecovered("episodes.csv has a step that is not a whole number") from None
    ends = [end for end in ends if end <= meta.step]
    if len(ends) != meta.episode:
        raise SeedsNotRecovered(
            f"episodes.csv holds {len(ends)} episodes up to step {meta.step}, "
            f"the checkpoint {meta.episode}"
        )
    seeds = recover_episode_seeds(
        cfg, act_dim, meta.step, ends, meta.numpy_rng, meta.partial_episode.get("seed")
    )
    return _Episodes([0] + ends, seeds, meta.step)


def _load_segment(path: Path, fields) -> dict[str, np.ndarray]:
    try:
        with np.load(regular_file(path), allow_pickle=False) as npz:
            return {f: npz[f] for f in fields}
    except (OSError, ValueError, KeyError) as exc:
        raise RunError(f"{path} is unreadable ({exc})") from None


class _NotReplayable(Exception):
    """A segment whose rows replaying does not give back: copied as stored."""


def _as_replay(
    rows,
    start: int,
    stop: int,
    episodes: _Episodes,
    actions: np.ndarray,
    first: int,
    env,
    scaler: ActionScaler,
) -> bytes:
    """The replay file of the segment holding `rows` (transitions start..stop-1); `actions` are
    every kept transition's, from transition `first` on."""
    pieces = episodes.overlapping(start, stop)
    head, lead = 0, actions[:0]
    if pieces and pieces[0][1] < start:
        if pieces[0][1] < first:  # it began in transitions no segment keeps: no seed replays it
            head = min(pieces[0][2], stop) - start
            pieces = pieces[1:]
        else:
            lead = actions[pieces[0][1] - first : start - first]
    lengths, digests = [], []
    for seed, begin, end in pieces:
        lo, hi = max(begin, start), min(end, stop)
        stored = {f: rows[f][lo - start : hi - start] for f in TRANSITION_FIELDS}
        before = lead if begin < start else actions[:0]
        try:
            replayed = replay_rows(
                env, scaler, seed, np.concatenate([before, stored["act"]]), skip=len(before)
            )
        except Exception as exc:  # noqa: BLE001 - whatever stops a replay, the rows go as stored
            raise _NotReplayable(
                f"the episode at transitions {begin}.. ({describe(exc)})"
            ) from None
        if not same_rows(replayed, stored):
            raise _NotReplayable(
                f"the episode at transitions {begin}..{end - 1} does not replay to its stored rows"
            )
        lengths.append(hi - lo)
        digests.append(np.frombuffer(rows_digest(stored), np.uint8))
    arrays = {
        "version": np.int64(VERSION),
        "act": rows["act"],
        "seeds": np.array([p[0] for p in pieces], np.int64),
        "lengths": np.array(lengths, np.int64),
        "lead_actions": lead,
        "digests": np.array(digests, np.uint8).reshape(len(pieces), 32),
        **{f"head_{f}": rows[f][:head] for f in HEAD_FIELDS},
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def replay_files(
    run: Path, checkpoint: Path, wanted: list[str]
) -> tuple[dict[str, bytes], list[str]]:
    """The replay file of each of `wanted` (segments `checkpoint` names) that replays to its
    stored rows, by segment name; and a note for each kept as stored, saying why."""
    if not wanted:
        return {}, []
    cfg = run_config_record(run)[1]
    env = make_env(cfg.env_id, cfg.env_kwargs)
    try:
        scaler = ActionScaler(env.action_space)
        meta = CheckpointStore(run).load(checkpoint, with_buffer=False).record()
        try:
            episodes = _run_episodes(run, cfg, meta, env.action_space.shape[0])
        except SeedsNotRecovered as exc:
            return {}, [f"its buffer is carried as stored: {exc}"]
        paths, named = RunPaths(run), meta.buffer_segments
        first = segment_range(named[0])[0]
        actions = np.concatenate([_load_segment(paths.segment(s), ("act",))["act"] for s in named])
        found, notes = {}, []
        for seg in wanted:
            start, stop = segment_range(seg)
            rows = _load_segment(paths.segment(seg), TRANSITION_FIELDS)
            try:
                found[seg] = _as_replay(rows, start, stop, episodes, actions, first, env, scaler)
            except _NotReplayable as exc:
                notes.append(f"{seg} is carried as stored: {exc}")
        return found, notes
    finally:
        env.close()


__all__ = [
    "HEAD_FIELDS",
    "KEYS",
    "NotRebuilt",
    "REPLAY_RE",
    "VERSION",
    "replay_files",
    "replay_name",
    "segment_of",
]
