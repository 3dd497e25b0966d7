"""The files of one record, as a save takes them from a run: its logs and status copied as plain
files, the policy of its latest checkpoint that loads (and the newer ones it passed over, damaged),
the checkpoint and buffer segments a carry takes (as replay files where they replay exactly), and
the bytes git would add for them.
"""

from __future__ import annotations

import io
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from redq_cli.errors import NotRegularFile, RunError, UnsafePath
from redq_cli.runs.durable import json_text, write_atomic
from redq_cli.runs.paths import RunPaths, is_segment_name, open_regular
from redq_cli.runs.published import POLICY_FILE, POLICY_META, publish_policy
from redq_cli.runs.reading import read_json
from redq_cli.runs.store import CheckpointStore
from redq_cli.sweep.replay_carry import replay_files, replay_name

CHECKPOINT_FILES = ("meta.json", "state.pt", "episode.npz")


def regular_bytes(path: Path) -> bytes:
    """The bytes of a regular file, opened without following a link (runs/paths.py
    `open_regular`: a FIFO or device is refused, never read)."""
    try:
        with open_regular(path, "rb", follow=False) as fh:
            return fh.read()
    except (UnsafePath, NotRegularFile) as exc:
        raise RunError(f"{exc}; records copy plain files only") from None
    except OSError as exc:
        raise RunError(f"{path} cannot be read as a plain file ({exc.strerror or exc})") from None


def stored_size(data: bytes) -> int:
    """About what git adds for a new file: its zlib-compressed size."""
    return len(zlib.compress(data, 6))


def compact_segment(data: bytes) -> bytes:
    """A buffer segment (npz) recompressed when that saves at least a tenth, else as it is."""
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue() if buf.tell() < 0.9 * len(data) else data


@dataclass
class PolicyPick:
    """The checkpoint a save takes the policy (and a carry its state) from, and what it passed
    over."""

    files: dict[str, bytes]  # policy.pt, policy.json
    step: int
    checkpoint: Path
    passed_over: list[str]  # each newer checkpoint that is damaged, with why


def published_policy(staging: Path, run: Path) -> Optional[PolicyPick]:
    """The policy of `run`'s latest checkpoint that loads, or None without a checkpoint.

    A finished record keeps it; a carried run has its checkpoint instead (the policy is in
    there)."""
    store = CheckpointStore(run)
    if not store.checkpoints():
        return None
    passed_over: list[str] = []
    loaded = store.load_first(
        store.candidates("latest", lambda text: None),
        with_buffer=False,
        warn=lambda text: passed_over.append(text.removeprefix("warning: ")),
    )
    meta = loaded.record()
    folder = staging / ".policy"
    folder.mkdir()
    publish_policy(folder, loaded.tensors["agent"], meta.step, meta.episode, loaded.path.name)
    files = {name: (folder / name).read_bytes() for name in (POLICY_FILE, POLICY_META)}
    shutil.rmtree(folder)
    return PolicyPick(files, meta.step, loaded.path, [p.split("; ")[0] for p in passed_over])


def carry_files(
    run: Path,
    checkpoint: Path,
    previous: Optional[Path],
    by_replay: bool = True,
    notes: Optional[list[str]] = None,
) -> dict[str, bytes]:
    """The files of `run`'s checkpoint and its segments, by relative path. A segment the previous
    carry of the run holds, in either form, is reused from it (a segment's name fixes its content);
    a new one becomes a replay file (sweep/replay_carry.py: its actions and episode seeds, a
    fraction of the bytes) where `by_replay` and it replays to its stored rows, else it is copied
    as stored, and `notes` gets why."""
    paths = RunPaths(run)
    files = {
        f"checkpoints/{checkpoint.name}/{name}": regular_bytes(
            paths.checkpoint_file(checkpoint, name)
        )
        for name in CHECKPOINT_FILES
    }
    files["checkpoints/latest"] = (checkpoint.name + "\n").encode()
    segments = read_json(paths.checkpoint_file(checkpoint, "meta.json")).get("buffer_segments", [])
    kept = previous / "checkpoints" / "buffer" if previous is not None else None
    fresh = []
    for seg in segments:
        if not isinstance(seg, str) or not is_segment_name(seg):
            raise RunError(f"{checkpoint}/meta.json names {seg!r}, not a buffer segment")
        reused = [
            name for name in (replay_name(seg), seg) if kept is not None and (kept / name).is_file()
        ][:1]
        for name in reused:
            files[f"checkpoints/buffer/{name}"] = regular_bytes(kept / name)
        if not reused:
            fresh.append(seg)
    replays, why = replay_files(run, checkpoint, fresh) if by_replay else ({}, [])
    if notes is not None:
        notes.extend(why)
    for seg in fresh:
        if seg in replays:
            files[f"checkpoints/buffer/{replay_name(seg)}"] = replays[seg]
        else:
            files[f"checkpoints/buffer/{seg}"] = compact_segment(regular_bytes(paths.segment(seg)))
    return files


def write_tree(root: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        target = root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(target, data)


def new_bytes(files: dict[str, bytes], previous: Optional[Path]) -> int:
    """Bytes git would add for `files` over the record already in the repository (same path,
    same bytes: 0)."""
    total = 0
    for rel, data in files.items():
        old = previous / rel if previous is not None else None
        if old is not None and old.is_file() and not old.is_symlink() and old.read_bytes() == data:
            continue
        total += stored_size(data)
    return total


def json_bytes(data: dict) -> bytes:
    """A record's manifest as strict JSON (NaN or infinity as null, as in every record we write)."""
    return (json_text(data, "record.json", indent=1, refuse=False) + "\n").encode()
