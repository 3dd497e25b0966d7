"""Run folders and the checkpoint store.

Run folder contract (see DESIGN.md): config.json, episodes.csv, evals.csv,
checkpoints/, videos/, frames/.

A checkpoint is a directory `checkpoints/step-<step>/` holding
  meta.json    counters, RNG states of python/numpy, progress statistics, sha256 of the other files
  state.pt     tensors only (weights, optimizer states, torch RNG), loaded with weights_only=True
  episode.npz  the partial episode (reset seed, actions so far, current observation)
The replay buffer lives beside them in `checkpoints/buffer/` as append-only
segments of the transitions added between two checkpoints; a checkpoint names
the segments it needs. Nothing here ever unpickles: JSON, npz with
allow_pickle=False and torch.load(weights_only=True) only.

Each checkpoint is written under a temporary name, fsynced, renamed into place,
and only then do the `latest` / `best` pointers move, so a crash at any moment
leaves the previous complete checkpoint loadable.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Optional

import numpy as np
import torch

FORMAT_VERSION = 1
CHECKPOINT_PREFIX = "step-"


class RunError(Exception):
    """A problem with a run folder or checkpoint the user can act on (exit code 2)."""


class CheckpointCorrupt(RunError):
    """A checkpoint file is missing, truncated or does not match its checksum."""


class CheckpointWriteError(RuntimeError):
    """Saving failed (disk full, permission denied, ...); the previous checkpoint is untouched."""


# ---------------------------------------------------------------------------- small file helpers

def fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_durable(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def write_atomic(path: Path, data: bytes) -> None:
    """Write to a temporary sibling, fsync, rename over `path`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{secrets.token_hex(4)}")
    try:
        write_bytes_durable(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def write_json_atomic(path: Path, obj: Any) -> None:
    write_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def read_json(path: Path) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise RunError(f"{path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointCorrupt(f"{path} is not valid JSON ({exc})") from None


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# ---------------------------------------------------------------------------- run folders

def unique_run_dir(runs_dir: Path, name: str) -> Path:
    """Create and return runs_dir/name, or name-1, name-2, ... : never an existing folder."""
    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    candidate, k = runs_dir / name, 0
    while True:
        try:
            candidate.mkdir()
            return candidate
        except FileExistsError:
            k += 1
            candidate = runs_dir / f"{name}-{k}"


def is_run_dir(path: Path) -> bool:
    return (Path(path) / "config.json").is_file()


def require_run_dir(path: Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise RunError(f"{path} does not exist")
    if not is_run_dir(path):
        raise RunError(f"{path} is not a run folder (no config.json)")
    return path


def find_latest_run(runs_dir: Path) -> Path:
    """The run folder under runs_dir (searched recursively, e.g. inside sweeps) updated last."""
    runs_dir = Path(runs_dir)
    runs = [p.parent for p in runs_dir.glob("**/config.json")] if runs_dir.is_dir() else []
    if not runs:
        raise RunError(f"no runs found under {runs_dir}/ (train one with `redq train lunar`)")

    def updated(run: Path) -> float:
        files = [run / "episodes.csv", run / "evals.csv", run / "config.json", run / "checkpoints" / "latest"]
        return max(f.stat().st_mtime for f in files if f.exists())

    return max(runs, key=updated)


class CsvLog:
    """Append-only CSV with a fixed header, flushed per row so a kill loses at most one row."""

    def __init__(self, path: Path, columns: Iterable[str]) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        if not self.path.exists() or self.path.stat().st_size == 0:
            with open(self.path, "w", newline="") as fh:
                csv.writer(fh).writerow(self.columns)

    def append(self, row: dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as fh:
            csv.writer(fh).writerow([_fmt(row[c]) for c in self.columns])

    def truncate_after(self, step: int) -> None:
        """Drop rows with step > `step` (and a cut-off last line) so a resume re-creates them once."""
        rows = read_csv_rows(self.path)
        kept = [r for r in rows if float(r["step"]) <= step]
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.columns)
        for r in kept:
            writer.writerow([r[c] for c in self.columns])
        write_atomic(self.path, buf.getvalue().encode())


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value) if value == value else "nan"
    return value


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    """Rows of a run CSV; a cut-off or malformed line (a run killed mid-write) is skipped."""
    path = Path(path)
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        columns = reader.fieldnames or []
        rows = []
        for row in reader:
            if None in row or any(row.get(c) in (None, "") for c in columns):
                continue
            try:
                float(row["step"])
            except (KeyError, ValueError):
                continue
            rows.append(row)
    return rows


# ---------------------------------------------------------------------------- checkpoints

@dataclass
class LoadedCheckpoint:
    path: Path
    meta: dict[str, Any]
    tensors: dict[str, Any]
    episode: dict[str, np.ndarray]


class CheckpointStore:
    """checkpoints/ of one run: save, rotate, point, load, fall back."""

    def __init__(self, run_dir: Path, keep: int = 3, milestone_every: int = 0) -> None:
        self.root = Path(run_dir) / "checkpoints"
        self.buffer_dir = self.root / "buffer"
        self.keep = keep
        self.milestone_every = milestone_every  # steps at its multiples are kept for good (0: none)
        self.saved_buffer_upto: Optional[int] = None  # transitions already in segments
        self._segments: list[str] = []  # segments the next checkpoint will reference

    # -------------------------------------------------------------- listing
    def checkpoints(self) -> list[Path]:
        """Complete checkpoint directories, oldest first."""
        if not self.root.is_dir():
            return []
        found = [p for p in self.root.iterdir()
                 if p.is_dir() and p.name.startswith(CHECKPOINT_PREFIX) and (p / "meta.json").exists()]
        return sorted(found, key=lambda p: int(p.name[len(CHECKPOINT_PREFIX):]))

    def pointer(self, name: str) -> Optional[Path]:
        file = self.root / name
        if not file.exists():
            return None
        target = self.root / file.read_text().strip()
        return target if target.is_dir() else None

    def resolve(self, which: str | int = "latest") -> Path:
        """'latest', 'best' or a step number -> checkpoint directory."""
        if isinstance(which, int) or str(which).isdigit():
            path = self.root / f"{CHECKPOINT_PREFIX}{int(which):010d}"
            if not path.is_dir():
                steps = ", ".join(str(int(p.name[len(CHECKPOINT_PREFIX):])) for p in self.checkpoints()) or "none"
                raise RunError(f"no checkpoint at step {which} in {self.root} (available: {steps})")
            return path
        if which not in ("latest", "best"):
            raise RunError(f"--checkpoint must be latest, best or a step number, got {which!r}")
        path = self.pointer(which)
        if path is None and which == "best":
            path = self.pointer("latest")
        if path is None:
            complete = self.checkpoints()
            if not complete:
                raise RunError(f"{self.root.parent} has no checkpoint yet")
            path = complete[-1]
        return path

    def is_milestone(self, path: Path) -> bool:
        return self.milestone_every > 0 and int(path.name[len(CHECKPOINT_PREFIX):]) % self.milestone_every == 0

    # -------------------------------------------------------------- saving
    def save(self, step: int, meta: dict[str, Any], tensors: dict[str, Any],
             episode: dict[str, np.ndarray], buffer, is_best: bool = False) -> Path:
        """Write one complete checkpoint; on any failure the previous one stays intact."""
        try:
            return self._save(step, meta, tensors, episode, buffer, is_best)
        except OSError as exc:
            raise CheckpointWriteError(
                f"could not write the checkpoint for step {step} in {self.root}: {exc.strerror or exc}; "
                "the previous checkpoint is intact") from exc

    def _save(self, step, meta, tensors, episode, buffer, is_best) -> Path:
        self.root.mkdir(parents=True, exist_ok=True)
        self.buffer_dir.mkdir(exist_ok=True)
        segments = self._save_buffer_segment(buffer)
        state_bytes = _torch_bytes(tensors)
        episode_bytes = _npz_bytes(episode)
        meta = dict(meta, format_version=FORMAT_VERSION, step=step, buffer_added=buffer.added,
                    buffer_segments=segments,
                    sha256={"state.pt": sha256(state_bytes), "episode.npz": sha256(episode_bytes)})
        final = self.root / f"{CHECKPOINT_PREFIX}{step:010d}"
        tmp = self.root / f".tmp-{final.name}-{secrets.token_hex(4)}"
        tmp.mkdir()
        try:
            write_bytes_durable(tmp / "state.pt", state_bytes)
            write_bytes_durable(tmp / "episode.npz", episode_bytes)
            write_bytes_durable(tmp / "meta.json", json.dumps(meta, indent=1).encode())
            fsync_dir(tmp)
            if final.exists():  # the same step saved again: swap, never leave the step missing
                old = self.root / f".tmp-old-{final.name}-{secrets.token_hex(4)}"
                os.rename(final, old)
                os.rename(tmp, final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.rename(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        fsync_dir(self.root)
        write_atomic(self.root / "latest", final.name.encode())
        if is_best:
            write_atomic(self.root / "best", final.name.encode())
        self.rotate()
        return final

    def _save_buffer_segment(self, buffer) -> list[str]:
        """Write the transitions added since the last save; return the segments still needed."""
        first_resident = max(0, buffer.added - buffer.capacity)
        start = max(self.saved_buffer_upto or 0, first_resident)
        if buffer.added > start:
            name = f"seg-{start:012d}-{buffer.added:012d}-{secrets.token_hex(3)}.npz"
            write_atomic(self.buffer_dir / name, _npz_bytes(buffer.rows(start, buffer.added)))
            self._segments = [*self._live_segments(first_resident), name]
        else:
            self._segments = self._live_segments(first_resident)
        self.saved_buffer_upto = buffer.added
        return list(self._segments)

    def _live_segments(self, first_resident: int) -> list[str]:
        return [s for s in self._segments if _segment_range(s)[1] > first_resident]

    def rotate(self) -> None:
        """Keep the newest `keep` checkpoints plus latest, best and milestones; drop unreferenced buffer segments."""
        complete = self.checkpoints()
        protected = {self.pointer("latest"), self.pointer("best")}
        for old in complete[:-self.keep]:
            if old not in protected and not self.is_milestone(old):
                shutil.rmtree(old, ignore_errors=True)
        for stale in self.root.glob(".tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)
        needed: set[str] = set(self._segments)
        for ckpt in self.checkpoints():
            try:
                needed.update(read_json(ckpt / "meta.json").get("buffer_segments", []))
            except RunError:
                continue
        if self.buffer_dir.is_dir():
            for seg in self.buffer_dir.glob("seg-*.npz"):
                if seg.name not in needed:
                    seg.unlink(missing_ok=True)

    # -------------------------------------------------------------- loading
    def load(self, path: Path, device: str | torch.device = "cpu", with_buffer: bool = True) -> LoadedCheckpoint:
        path = Path(path)
        meta = read_json(path / "meta.json")
        if meta.get("format_version") != FORMAT_VERSION:
            raise RunError(f"{path} has checkpoint format {meta.get('format_version')}, "
                           f"this redq-cli reads format {FORMAT_VERSION}")
        blobs = {}
        for name in ("state.pt", "episode.npz"):
            try:
                blobs[name] = (path / name).read_bytes()
            except FileNotFoundError:
                raise CheckpointCorrupt(f"{path / name} is missing") from None
            if sha256(blobs[name]) != meta.get("sha256", {}).get(name):
                raise CheckpointCorrupt(f"{path / name} is truncated or garbled (checksum mismatch)")
        tensors = torch.load(io.BytesIO(blobs["state.pt"]), map_location=device, weights_only=True)
        with np.load(io.BytesIO(blobs["episode.npz"]), allow_pickle=False) as npz:
            episode = {k: npz[k] for k in npz.files}
        if with_buffer:
            for seg in meta["buffer_segments"]:
                if not (self.buffer_dir / seg).exists():
                    raise CheckpointCorrupt(f"{self.buffer_dir / seg} (replay buffer segment) is missing")
        return LoadedCheckpoint(path, meta, tensors, episode)

    def restore_buffer(self, loaded: LoadedCheckpoint, buffer) -> None:
        added = loaded.meta["buffer_added"]
        first_resident = max(0, added - buffer.capacity)
        for seg in loaded.meta["buffer_segments"]:
            start, stop = _segment_range(seg)
            try:
                with np.load(self.buffer_dir / seg, allow_pickle=False) as npz:
                    rows = {k: npz[k] for k in npz.files}
            except (OSError, ValueError) as exc:
                raise CheckpointCorrupt(f"{self.buffer_dir / seg} is unreadable ({exc})") from None
            stop = min(stop, added)
            lo = max(start, first_resident)
            if lo < stop:
                buffer.put_rows(lo, {k: v[lo - start: stop - start] for k, v in rows.items()})
        buffer.added = added
        self._segments = list(loaded.meta["buffer_segments"])
        self.saved_buffer_upto = added

    def load_with_fallback(self, device: str | torch.device = "cpu", warn=print) -> LoadedCheckpoint:
        """The latest complete checkpoint; a corrupt one is reported and the previous one tried."""
        candidates = self.checkpoints()
        latest = self.pointer("latest")
        if latest in candidates:  # newer dirs than `latest` can exist only if the pointer write died
            candidates = candidates[: candidates.index(latest) + 1]
        if not candidates:
            raise RunError(f"{self.root.parent} has no checkpoint to resume from")
        for path in reversed(candidates):
            try:
                return self.load(path, device=device)
            except CheckpointCorrupt as exc:
                problem = str(exc)
            except (RuntimeError, EOFError, ValueError, OSError) as exc:
                problem = f"{path} could not be read ({exc})"
            # Set the broken checkpoint aside (never delete what a user has) so it is not picked again.
            aside = self.root / f"corrupt-{path.name}-{secrets.token_hex(2)}"
            os.rename(path, aside)
            warn(f"warning: {problem}; moved it to {aside.name} and fell back to the previous checkpoint")
        raise RunError(f"no readable checkpoint in {self.root}")


def _segment_range(name: str) -> tuple[int, int]:
    parts = name.split("-")
    return int(parts[1]), int(parts[2])


def _torch_bytes(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()
