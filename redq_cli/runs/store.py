"""The checkpoint store: checkpoints/ of one run folder.

A checkpoint is a directory `checkpoints/step-<step>/` holding
  meta.json    counters, RNG states of python/numpy, progress statistics, sha256 of the other files
               (a `CheckpointMeta` record, runs/records.py)
  state.pt     tensors only (weights, optimizer states, torch RNG), loaded with weights_only=True
  episode.npz  the partial episode (reset seed, actions so far, current observation)
The replay buffer lives beside them in `checkpoints/buffer/` as append-only
segments of the transitions added between two checkpoints (runs/segments.py);
a checkpoint names the segments it needs. Nothing here ever unpickles: JSON,
npz with allow_pickle=False and torch.load(weights_only=True) only.

Each checkpoint is written under a temporary name, fsynced, renamed into place,
and only then do the `latest` / `best` pointers move, so a crash at any moment
leaves the previous complete checkpoint loadable.

Every path comes from runs/paths.py's RunPaths: names read from the run's own files
(pointers, segment lists) are checked against the store's patterns and kept
inside the run, links are never followed, and rotation deletes only names the
store itself writes. Any failure to read a checkpoint, whatever the library
underneath raises, makes it *damaged*: `resume` sets it aside and falls back,
`eval` and `render` skip it and change nothing.

Saving, rotating and loading share one set of invariants (what a complete
checkpoint is, what may be deleted), so they stay together here; only the
buffer segments' bookkeeping lives in runs/segments.py.
"""

from __future__ import annotations

import hashlib
import io
import os
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from redq_cli.checks import is_integer, is_step_text
from redq_cli.errors import (
    CheckpointCorrupt,
    CheckpointWriteError,
    NewerFormat,
    RunError,
    UnsafePath,
    Warn,
    describe,
)
from redq_cli.runs.durable import fsync_dir, json_text, write_atomic, write_bytes_durable
from redq_cli.runs.paths import RunPaths, checkpoint_name, checkpoint_step, is_temporary_name
from redq_cli.runs.reading import read_json, regular_file
from redq_cli.runs.records import CHECKPOINT_FORMAT, CheckpointMeta, parse_store_meta
from redq_cli.runs.segments import BufferSegments, npz_bytes

FORMAT_VERSION = CHECKPOINT_FORMAT


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass
class LoadedCheckpoint:
    path: Path
    meta: dict[str, Any]  # the store's keys checked; `record()` checks the trainer's
    tensors: dict[str, Any]
    episode: dict[str, np.ndarray]

    def record(self) -> CheckpointMeta:
        """The whole meta.json as a typed record (RecordDamaged when any key is wrong)."""
        return CheckpointMeta.parse(self.meta, self.path / "meta.json", checkpoint_dir=self.path)


class CheckpointStore:
    """checkpoints/ of one run: save, rotate, point, load, fall back."""

    def __init__(self, run_dir: Path, keep: int = 3, milestone_every: int = 0) -> None:
        self.paths = RunPaths(run_dir)
        self.keep = keep
        self.milestone_every = milestone_every  # steps at its multiples are kept for good (0: none)
        self.segments = BufferSegments(self.paths)

    # -------------------------------------------------------------- listing
    def checkpoints(self) -> list[Path]:
        """Complete checkpoint directories, oldest first."""
        return self.paths.complete_checkpoints()

    def pointer(self, name: str) -> Optional[Path]:
        """The checkpoint a pointer names; None when absent; UnsafePath when its content is not a
        checkpoint name."""
        file = self.paths.pointer(name)
        if not file.exists():
            return None
        try:
            target = regular_file(file, limit=64).read_text(errors="replace").strip()
        except OSError as exc:
            raise UnsafePath(f"{file} cannot be read ({exc.strerror or exc})") from None
        path = self.paths.checkpoint(target)  # refuses anything but step-<digits>, links included
        return path if path.is_dir() else None

    def _pointer_or_warn(self, name: str, warn: Warn) -> Optional[Path]:
        try:
            return self.pointer(name)
        except CheckpointCorrupt as exc:  # UnsafePath, or not a regular file
            warn(f"warning: ignoring the `{name}` pointer: {exc}")
            return None

    def candidates(self, which: str | int = "latest", warn: Warn = print) -> list[Path]:
        """Checkpoints to try for 'latest', 'best' or a step, best first; older ones follow as
        fallbacks.

        A step number names exactly one checkpoint (no fallback: the user asked for it).
        'best' falls back to the latest chain when its checkpoint is damaged or gone.
        """
        if is_integer(which) or is_step_text(which):
            step = int(which)
            path = self.paths.checkpoint(checkpoint_name(step)) if step < 10**10 else None
            if path is None or path not in self.checkpoints():
                steps = (
                    ", ".join(str(checkpoint_step(p.name)) for p in self.checkpoints()) or "none"
                )
                raise RunError(
                    f"no checkpoint at step {which} in {self.paths.checkpoints} (available: "
                    f"{steps})"
                )
            return [path]
        if which not in ("latest", "best"):
            raise RunError(f"--checkpoint must be latest, best or a step number, got {which!r}")
        complete = self.checkpoints()
        latest = self._pointer_or_warn("latest", warn)
        if latest in complete:  # newer dirs than `latest` can exist only if the pointer write died
            complete = complete[: complete.index(latest) + 1]
        chain = list(reversed(complete))
        if which == "best":
            best = self._pointer_or_warn("best", warn)
            if best in chain:
                chain.remove(best)
                chain.insert(0, best)
        if not chain:
            raise RunError(f"{self.paths.root} has no checkpoint yet")
        return chain

    def resolve(self, which: str | int = "latest") -> Path:
        """'latest', 'best' or a step number -> checkpoint directory (the first candidate)."""
        return self.candidates(which)[0]

    def is_milestone(self, path: Path) -> bool:
        """A checkpoint at a multiple of --milestone-every: kept beyond --keep's rotation."""
        return self.milestone_every > 0 and checkpoint_step(path.name) % self.milestone_every == 0

    # -------------------------------------------------------------- saving
    def save(
        self,
        step: int,
        meta: dict[str, Any],
        tensors: dict[str, Any],
        episode: dict[str, np.ndarray],
        buffer,
        is_best: bool = False,
    ) -> Path:
        """Write one complete checkpoint; on any failure the previous one stays intact."""
        try:
            return self._save(step, meta, tensors, episode, buffer, is_best)
        except OSError as exc:
            raise CheckpointWriteError(
                f"could not write the checkpoint for step {step} in {self.paths.root}: "
                f"{exc.strerror or exc}; the previous checkpoint is intact"
            ) from exc

    def _save(self, step, meta, tensors, episode, buffer, is_best) -> Path:
        folder = self.paths.checkpoints
        folder.mkdir(parents=True, exist_ok=True)
        self.paths.buffer.mkdir(exist_ok=True)
        segments = self.segments.save(buffer)
        state_bytes = _torch_bytes(tensors)
        episode_bytes = npz_bytes(episode)
        meta = dict(
            meta,
            format_version=FORMAT_VERSION,
            step=step,
            buffer_added=buffer.added,
            buffer_segments=segments,
            sha256={"state.pt": sha256(state_bytes), "episode.npz": sha256(episode_bytes)},
        )
        final = self.paths.checkpoint(checkpoint_name(step))
        tmp = folder / f".tmp-{final.name}-{secrets.token_hex(4)}"
        tmp.mkdir()
        try:
            write_bytes_durable(tmp / "state.pt", state_bytes)
            write_bytes_durable(tmp / "episode.npz", episode_bytes)
            text = json_text(meta, final, indent=1, refuse=False)  # NaN, inf as null: still JSON
            write_bytes_durable(tmp / "meta.json", text.encode())
            fsync_dir(tmp)
            if final.exists():  # the same step saved again: swap, never leave the step missing
                old = folder / f".tmp-old-{final.name}-{secrets.token_hex(4)}"
                os.rename(final, old)
                os.rename(tmp, final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.rename(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        fsync_dir(folder)
        write_atomic(self.paths.pointer("latest"), final.name.encode())
        if is_best:
            write_atomic(self.paths.pointer("best"), final.name.encode())
        self.rotate()
        return final

    def rotate(self) -> None:
        """Keep the newest `keep` checkpoints plus latest, best and milestones; drop unreferenced
        buffer segments.

        Only names of the store's own patterns are ever deleted, and never through a link.
        """
        complete = self.checkpoints()
        protected = {
            self._pointer_or_warn("latest", lambda _: None),
            self._pointer_or_warn("best", lambda _: None),
        }
        for old in complete[: -self.keep]:
            if old not in protected and not self.is_milestone(old):
                shutil.rmtree(old, ignore_errors=True)
        for stale in self.paths.entries(self.paths.checkpoints):
            if is_temporary_name(stale.name) and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)
        needed: set[str] = set()
        for ckpt in self.checkpoints():
            try:
                needed.update(self._read_meta(ckpt)["buffer_segments"])
            except NewerFormat:
                return  # a newer version's checkpoint may need any segment: prune nothing
            except RunError:
                continue
        self.segments.prune(needed)

    # -------------------------------------------------------------- loading
    def _read_meta(self, path: Path) -> dict[str, Any]:
        meta_file = self.paths.checkpoint_file(path, "meta.json")
        return parse_store_meta(read_json(meta_file), meta_file, checkpoint_dir=path)

    def load(
        self, path: Path, device: str | torch.device = "cpu", with_buffer: bool = True
    ) -> LoadedCheckpoint:
        """Read and verify one checkpoint; any problem raises CheckpointCorrupt (the checkpoint is
        damaged)."""
        try:
            return self._load(Path(path), device, with_buffer)
        except (CheckpointCorrupt, NewerFormat):
            raise
        except Exception as exc:  # noqa: BLE001 - torch/numpy raise many types for a bad file; all mean damaged
            raise CheckpointCorrupt(f"{path} could not be read ({describe(exc)})") from None

    def _load(self, path: Path, device, with_buffer: bool) -> LoadedCheckpoint:
        self.paths.checkpoint(path.name)
        meta = self._read_meta(path)
        blobs = {}
        for name in ("state.pt", "episode.npz"):
            file = regular_file(self.paths.checkpoint_file(path, name))
            try:
                blobs[name] = file.read_bytes()
            except FileNotFoundError:
                raise CheckpointCorrupt(f"{file} is missing") from None
            if sha256(blobs[name]) != meta["sha256"][name]:
                raise CheckpointCorrupt(f"{file} is truncated or garbled (checksum mismatch)")
        try:
            tensors = torch.load(
                io.BytesIO(blobs["state.pt"]), map_location=device, weights_only=True
            )
        except Exception as exc:  # noqa: BLE001 - UnpicklingError, RuntimeError, ...: all mean damaged
            raise CheckpointCorrupt(
                f"{path / 'state.pt'} is not a tensors-only file ({describe(exc)})"
            ) from None
        if not isinstance(tensors, dict):
            raise CheckpointCorrupt(f"{path / 'state.pt'} does not hold a dict of tensors")
        try:
            with np.load(io.BytesIO(blobs["episode.npz"]), allow_pickle=False) as npz:
                episode = {k: npz[k] for k in npz.files}
        except Exception as exc:  # noqa: BLE001
            raise CheckpointCorrupt(
                f"{path / 'episode.npz'} is not a plain npz ({describe(exc)})"
            ) from None
        missing = self.segments.missing(meta["buffer_segments"]) if with_buffer else None
        if missing is not None:
            raise CheckpointCorrupt(f"{missing} (replay buffer segment) is missing")
        return LoadedCheckpoint(path, meta, tensors, episode)

    def restore_buffer(self, loaded: LoadedCheckpoint, buffer) -> None:
        """The replay buffer as it was at `loaded`; later saves append segments after it."""
        self.segments.restore(loaded.meta, buffer)

    def load_first(
        self,
        candidates: list[Path],
        device: str | torch.device = "cpu",
        with_buffer: bool = True,
        warn: Warn = print,
        apply: Optional[Callable[[LoadedCheckpoint], Any]] = None,
        set_aside: bool = False,
    ) -> LoadedCheckpoint:
        """The first candidate that loads (and that `apply` accepts); each damaged one is reported.

        With `set_aside` (resume, which holds the run's lock) a damaged checkpoint
        is moved to `corrupt-<name>-<hex>` so it is never picked again; without it
        (eval, render: another process may be training) nothing is changed.
        """
        for i, path in enumerate(candidates):
            try:
                loaded = self.load(path, device=device, with_buffer=with_buffer)
                if apply is not None:
                    apply(loaded)
                return loaded
            except RunError as exc:
                if not isinstance(exc, CheckpointCorrupt):
                    # a refusal about the run (e.g. another configuration), not damage to this
                    # checkpoint
                    raise
                problem = str(exc)
            except Exception as exc:  # noqa: BLE001 - every failure to load or restore means damaged
                problem = f"{path} could not be restored ({describe(exc)})"
            then = (
                "fell back to the previous checkpoint"
                if i + 1 < len(candidates)
                else "no older checkpoint is left"
            )
            if set_aside and not path.is_symlink():
                aside = self.paths.checkpoints / f"corrupt-{path.name}-{secrets.token_hex(2)}"
                os.rename(path, aside)
                warn(f"warning: {problem}; moved it to {aside.name} and {then}")
            else:
                warn(f"warning: {problem}; skipped it and {then}")
        raise RunError(f"no readable checkpoint in {self.paths.checkpoints}")

    def load_with_fallback(
        self,
        device: str | torch.device = "cpu",
        warn: Warn = print,
        apply: Optional[Callable[[LoadedCheckpoint], Any]] = None,
    ) -> LoadedCheckpoint:
        """For resume: the latest complete checkpoint that loads; damaged ones are set aside."""
        if not self.checkpoints():
            raise RunError(f"{self.paths.root} has no checkpoint to resume from")
        return self.load_first(
            self.candidates("latest", warn), device=device, warn=warn, apply=apply, set_aside=True
        )


def _torch_bytes(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()
