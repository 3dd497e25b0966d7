"""Typed, validated records of a run folder: checkpoint `meta.json` and `status.json`.

(`config.json` is a `RunConfig`; its parser in algo/config.py uses the checks here.)

A record read from disk is parsed into a dataclass, checking each key's type
and range and the counters against each other. A record that fails is
*damaged*: `RecordDamaged` names the file and the reason, and the caller
decides what damage means (fall back to an older checkpoint, skip a run,
refuse with exit 2). Nothing here imports torch.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from redq_cli.checks import (
    is_integer,
    need_dict,
    need_float,
    need_int,
    need_keys,
    need_list,
    need_optional_float,
    need_str,
)
from redq_cli.errors import CheckpointCorrupt, NewerFormat
from redq_cli.formatting import parse_iso
from redq_cli.returns import RETURN_WINDOW
from redq_cli.runs.paths import checkpoint_step, segment_range
from redq_cli.runs.reading import read_json

CHECKPOINT_FORMAT = 1
SHA256_RE = re.compile(r"[0-9a-f]{64}")


class RecordDamaged(CheckpointCorrupt):
    """A run-folder record with a wrong type, a value out of range or counters that disagree."""

    def __init__(self, path: Path | str, reason: str) -> None:
        super().__init__(f"{path} is damaged: {reason}")
        self.path, self.reason = path, reason


# ---------------------------------------------------------------------------- checkpoint meta.json

STORE_KEYS = {"format_version", "step", "buffer_added", "buffer_segments", "sha256"}


def parse_store_meta(
    data: Any, path: Path, checkpoint_dir: Optional[Path] = None
) -> dict[str, Any]:
    """Check the keys the checkpoint store writes into every meta.json; the rest belongs to the
    trainer.

    The store checks these itself before it opens anything a meta.json names;
    `CheckpointMeta.parse` checks the whole record. Raises RecordDamaged.
    """
    try:
        data = need_dict(data, "meta.json")
        missing = STORE_KEYS - set(data)
        if missing:
            raise ValueError(f"missing key(s) {', '.join(sorted(missing))}")
        version = need_int(data["format_version"], "format_version")
        # not damage: a newer redq-cli wrote it, and it must stay as it is
        if version > CHECKPOINT_FORMAT:
            raise NewerFormat(
                f"{path} was written by a newer redq-cli (checkpoint format_version {version}; "
                "this "
                f"version reads format {CHECKPOINT_FORMAT}); upgrade redq-cli to use it. Nothing "
                "was changed"
            )
        if version != CHECKPOINT_FORMAT:
            raise ValueError(
                f"checkpoint format {version}, this redq-cli reads format {CHECKPOINT_FORMAT}"
            )
        step = need_int(data["step"], "step")
        if checkpoint_dir is not None and checkpoint_step(checkpoint_dir.name) != step:
            raise ValueError(f"step {step} does not match the folder name {checkpoint_dir.name}")
        _segments(data["buffer_segments"], need_int(data["buffer_added"], "buffer_added"))
        sums = need_keys(data["sha256"], {"state.pt", "episode.npz"}, set(), "sha256")
        for name, digest in sums.items():
            if not isinstance(digest, str) or not SHA256_RE.fullmatch(digest):
                raise ValueError(f"sha256[{name}] is not a hex digest")
    except ValueError as exc:
        raise RecordDamaged(path, str(exc)) from None
    return data


def _segments(value: Any, added: int) -> list[tuple[int, int]]:
    """Ranges of segment names of the store's pattern, contiguous, ending at `added`."""
    names = [need_str(s, "buffer_segments[]") for s in need_list(value, "buffer_segments")]
    ranges = []
    for name in names:
        try:
            ranges.append(segment_range(name))
        except CheckpointCorrupt:
            raise ValueError(
                f"buffer segment {name!r} is not a segment name of the store"
            ) from None
    if not ranges:
        if added:
            raise ValueError(f"{added} transitions but no buffer segment")
        return ranges
    if any(start >= stop for start, stop in ranges):
        raise ValueError("a buffer segment is empty or reversed")
    for (_, stop), (next_start, _) in zip(ranges, ranges[1:]):
        if next_start != stop:
            raise ValueError("buffer segments are not contiguous")
    if ranges[-1][1] != added:
        raise ValueError(f"buffer segments end at {ranges[-1][1]}, not at buffer_added {added}")
    return ranges


@dataclass(frozen=True)
class CheckpointMeta:
    """meta.json of a training checkpoint: counters, RNG states, statistics, buffer segments,
    checksums."""

    format_version: int
    step: int
    episode: int
    updates: int
    train_time_s: float
    best_eval: Optional[float]
    recent_returns: list[float]
    numpy_rng: dict[str, Any]
    python_rng: list[Any]
    partial_episode: dict[str, Any]
    config: dict[str, Any]
    buffer_added: int
    buffer_segments: list[str]
    sha256: dict[str, str]
    latest_scalars: dict[str, float] = field(default_factory=dict)
    # Agent.summary(): update path, CrossQ's renorm phase
    agent: dict[str, Any] = field(default_factory=dict)

    REQUIRED = STORE_KEYS | {
        "episode",
        "updates",
        "train_time_s",
        "best_eval",
        "recent_returns",
        "numpy_rng",
        "python_rng",
        "partial_episode",
        "config",
    }
    OPTIONAL = {"latest_scalars", "agent"}

    @classmethod
    def parse(
        cls, data: Any, path: Path, checkpoint_dir: Optional[Path] = None
    ) -> "CheckpointMeta":
        """Check every key and the counters against each other. Raises RecordDamaged."""
        data = parse_store_meta(data, path, checkpoint_dir)
        try:
            return cls._parse(data)
        except ValueError as exc:
            raise RecordDamaged(path, str(exc)) from None

    @classmethod
    def _parse(cls, data: dict[str, Any]) -> "CheckpointMeta":
        need_keys(data, cls.REQUIRED, cls.OPTIONAL, "meta.json")
        step, added = data["step"], data["buffer_added"]
        episode = need_int(data["episode"], "episode")
        if episode > step:
            raise ValueError(f"episode ({episode}) cannot exceed step ({step})")
        if added != step:
            raise ValueError(
                f"buffer_added ({added}) must equal step ({step}): one transition per step"
            )
        returns = [
            need_float(r, "recent_returns[]")
            for r in need_list(data["recent_returns"], "recent_returns")
        ]
        if len(returns) > min(RETURN_WINDOW, episode):
            raise ValueError(
                f"{len(returns)} recent returns but {episode} episodes (at most {RETURN_WINDOW} "
                "kept)"
            )
        config = need_dict(data["config"], "config")
        capacity = config.get("buffer_size")
        ranges = _segments(data["buffer_segments"], added)
        if ranges and is_integer(capacity) and ranges[0][0] > max(0, added - capacity):
            raise ValueError(
                f"buffer segments start at {ranges[0][0]}; the resident transitions start at "
                f"{max(0, added - capacity)}"
            )
        partial = need_keys(data["partial_episode"], {"seed", "return"}, set(), "partial_episode")
        need_int(partial["seed"], "partial_episode.seed")
        need_float(partial["return"], "partial_episode.return")
        rng = need_keys(
            data["numpy_rng"],
            {"bit_generator", "state", "has_uint32", "uinteger"},
            set(),
            "numpy_rng",
        )
        need_str(rng["bit_generator"], "numpy_rng.bit_generator")
        python_rng = need_list(data["python_rng"], "python_rng")
        if len(python_rng) != 3 or not isinstance(python_rng[1], list):
            raise ValueError("python_rng must be [version, [state...], gauss]")
        scalars = need_dict(data.get("latest_scalars", {}), "latest_scalars")
        # A scalar that was NaN or infinite is written as null (JSON has no NaN): read as NaN again.
        scalars = {
            k: math.nan if v is None else need_float(v, f"latest_scalars.{k}", finite=False)
            for k, v in scalars.items()
        }
        return cls(
            format_version=data["format_version"],
            step=step,
            episode=episode,
            updates=need_int(data["updates"], "updates"),
            train_time_s=need_float(data["train_time_s"], "train_time_s", minimum=0.0),
            best_eval=need_optional_float(data["best_eval"], "best_eval"),
            recent_returns=returns,
            numpy_rng=rng,
            python_rng=python_rng,
            partial_episode=partial,
            config=config,
            buffer_added=added,
            buffer_segments=list(data["buffer_segments"]),
            sha256=dict(data["sha256"]),
            latest_scalars=scalars,
            agent=need_dict(data.get("agent", {}), "agent"),
        )


# ---------------------------------------------------------------------------- status.json

STATES = ("running", "finished", "interrupted", "failed")


@dataclass(frozen=True)
class RunStatus:
    """status.json: the state of a run and one entry per training session."""

    data: dict[str, Any]

    OPTIONAL = {
        "sessions",
        "state",
        "steps",
        "step",
        "train_time_s",
        "last100",
        "best_eval",
        "stopped_time_s",
        "error",
        "updated_at",
        "agent",
    }

    @classmethod
    def parse(cls, data: Any, path: Path) -> "RunStatus":
        try:
            data = need_keys(data, set(), cls.OPTIONAL, "status.json")
            for key in ("steps", "step"):
                if key in data:
                    need_int(data[key], key)
            for key in ("train_time_s", "stopped_time_s"):
                if key in data:
                    need_float(data[key], key, minimum=0.0)
            for key in ("last100", "best_eval"):
                need_optional_float(data.get(key), key)
            if "state" in data and data["state"] not in STATES:
                raise ValueError(f"state must be one of {', '.join(STATES)}, got {data['state']!r}")
            for key in ("error", "updated_at"):
                if data.get(key) is not None:
                    need_str(data[key], key)
            need_dict(data.get("agent", {}), "agent")
            for session in need_list(data.get("sessions", []), "sessions"):
                session = need_dict(session, "sessions[]")
                for key in ("started_at", "ended_at", "outcome"):
                    if key in session:
                        need_str(session[key], f"sessions[].{key}")
                for key in ("start_step", "end_step", "pid"):
                    if key in session:
                        need_int(session[key], f"sessions[].{key}")
        except ValueError as exc:
            raise RecordDamaged(path, str(exc)) from None
        return cls(dict(data))

    @classmethod
    def read_or_empty(cls, path: Path, warn, then: str) -> dict[str, Any]:
        """status.json's data for a reader that can do without it: {} when absent; damaged: warn
        `then`, {}."""
        try:
            return cls.parse(read_json(path), path).data if path.exists() else {}
        except CheckpointCorrupt as exc:
            warn(f"warning: {exc}; {then}")
            return {}


def backwards_sessions(sessions: list[Any], now: dt.datetime) -> list[int]:
    """The 1-based numbers of the sessions that end before they start (the clock was set back while
    one trained): their wall-clock hours are unknown, counted as none, and the readers say so."""
    return [
        number
        for number, span in enumerate(session_spans(sessions, now), 1)
        if span is not None and span[1] < span[0]
    ]


def session_spans(
    sessions: list[Any], now: dt.datetime
) -> list[Optional[tuple[dt.datetime, dt.datetime]]]:
    """(start, end) of each status.json session, in order; a session without an end (one being
    recorded) ends `now`, and one whose times cannot be read is None. The one walk over the
    sessions: a run's wall-clock hours add the spans up (`redq ls`), its stopped time the gaps
    between them (status.json)."""
    spans: list[Optional[tuple[dt.datetime, dt.datetime]]] = []
    for session in sessions:
        try:
            start = parse_iso(session["started_at"])
            end = parse_iso(session["ended_at"]) if session.get("ended_at") else now
        except (KeyError, TypeError, ValueError):
            spans.append(None)
            continue
        spans.append((start, end))
    return spans
