"""checkpoints/buffer/: the replay buffer saved as append-only segments.

A segment `seg-<start>-<stop>-<hex>.npz` holds the transitions numbered
start..stop-1 (numbering counts every transition ever added; transition t
lives in slot t % capacity of the ring), i.e. those added between two saves.
A checkpoint lists in its meta.json the segments that still hold a
transition resident in the ring at its step; a segment no checkpoint lists
is deleted by the store's rotation (`prune`). Files are plain npz, read with
allow_pickle=False, and only names of the segment pattern are ever deleted.
"""

from __future__ import annotations

import io
import secrets
from typing import Any, Optional

import numpy as np

from redq_cli.errors import CheckpointCorrupt
from redq_cli.runs.durable import write_atomic
from redq_cli.runs.paths import RunPaths, is_segment_name, segment_range
from redq_cli.runs.reading import regular_file


class BufferSegments:
    """The segments of one run: write the new transitions, restore a buffer, delete what no
    checkpoint needs."""

    def __init__(self, paths: RunPaths) -> None:
        self.paths = paths
        self.saved_upto: Optional[int] = None  # transitions already in segments
        self.live: list[str] = []  # segments the next checkpoint will reference

    def save(self, buffer) -> list[str]:
        """Write the transitions added since the last save; return the segments still needed."""
        first_resident = max(0, buffer.added - buffer.capacity)
        start = max(self.saved_upto or 0, first_resident)
        still_resident = [s for s in self.live if segment_range(s)[1] > first_resident]
        if buffer.added > start:
            name = f"seg-{start:012d}-{buffer.added:012d}-{secrets.token_hex(3)}.npz"
            write_atomic(self.paths.segment(name), npz_bytes(buffer.rows(start, buffer.added)))
            still_resident.append(name)
        self.live = still_resident
        self.saved_upto = buffer.added
        return list(self.live)

    def missing(self, names: list[str]) -> Optional[str]:
        """The first of `names` that is not on disk (a checkpoint that needs it cannot be restored),
        else None."""
        return next(
            (str(self.paths.segment(s)) for s in names if not self.paths.segment(s).is_file()), None
        )

    def restore(self, meta: dict[str, Any], buffer) -> None:
        """Fill `buffer` with the transitions a checkpoint's meta (buffer_added, buffer_segments)
        names."""
        added = meta["buffer_added"]
        first_resident = max(0, added - buffer.capacity)
        for seg in meta["buffer_segments"]:
            start, stop = segment_range(seg)
            file = regular_file(self.paths.segment(seg))
            try:
                with np.load(file, allow_pickle=False) as npz:
                    rows = {k: npz[k] for k in npz.files}
            except (OSError, ValueError) as exc:
                raise CheckpointCorrupt(f"{file} is unreadable ({exc})") from None
            stop = min(stop, added)
            lo = max(start, first_resident)
            if lo < stop:
                buffer.put_rows(lo, {k: v[lo - start : stop - start] for k, v in rows.items()})
        buffer.added = added
        self.live = list(meta["buffer_segments"])
        self.saved_upto = added

    def prune(self, needed_by_checkpoints: set[str]) -> None:
        """Delete every segment that neither a checkpoint nor the next save needs (never through a
        link)."""
        needed = needed_by_checkpoints | set(self.live)
        for seg in self.paths.entries(self.paths.buffer):
            if is_segment_name(seg.name) and seg.name not in needed and not seg.is_symlink():
                seg.unlink(missing_ok=True)


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()
