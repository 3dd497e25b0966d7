"""A study's runs kept in a repository across machines: records of finished runs, carried state of the others.

A study takes longer than the life of the machine that trains it, so what
must outlive it goes into the repository as *records*, one folder per run
(`redq records save SWEEP RECORDS`):

- a finished run: config.json, status.json, episodes.csv, evals.csv and its
  published final policy (runs/published.py): a few hundred KB, enough for
  `redq ls`, `plot`, `eval`, `render` and `watch`;
- an unfinished run is *carried*: the same files plus its latest complete
  checkpoint (meta.json, state.pt, episode.npz, the `latest` pointer) and
  the replay-buffer segments that checkpoint names. Segments are
  append-only files named by the transitions they hold, so a later carry of
  the same run adds only its new segments and state; each is stored
  compressed where that makes it smaller (np.load reads both forms).
  Once the run has finished and its record is saved, the carried state is
  removed from the record.

`redq records restore RECORDS SWEEP` puts them back into a sweep folder,
where the same `redq sweep` command skips the finished runs and resumes the
carried ones from their checkpoint. A resume on another CPU is a legitimate
continuation, not a bit-exact one; status.json names each session's machine.

Carries are capped: a ledger (carry-ledger.json) adds up the bytes every
carry wrote, as git stores them (zlib), and a carry that would pass the cap
keeps only the record and policy: the run restarts later.

Every file copied is a regular file read without following links; every
folder is written under a temporary name and renamed into place, so an
interrupted save or restore leaves the previous state, never a half-written
record that a rerun would take as complete.
"""

from __future__ import annotations

import io
import os
import secrets
import shutil
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from redq_cli.checks import is_integer
from redq_cli.algo.field_roles import algorithm_differences
from redq_cli.errors import ConfigError, NotRegularFile, RunError, UnsafePath
from redq_cli.formatting import now_iso
from redq_cli.runs.durable import write_atomic, write_json_atomic
from redq_cli.runs.reading import read_json, run_config_record
from redq_cli.runs.paths import RunPaths, is_checkpoint_name, is_segment_name, open_regular
from redq_cli.runs.published import POLICY_FILE, POLICY_META, publish_policy
from redq_cli.runs.records import RunStatus
from redq_cli.runs.store import CheckpointStore

RECORD_FILES = ("config.json", "status.json", "episodes.csv", "evals.csv")
CHECKPOINT_FILES = ("meta.json", "state.pt", "episode.npz")
DEFAULT_CAP_MB = 200.0
Say = Callable[[str], None]


@dataclass
class Ledger:
    """carry-ledger.json: one entry per carry (run, step, bytes as git stores them, when, on which CPU)."""

    path: Path
    cap_bytes: int
    entries: list[dict] = field(default_factory=list)

    @classmethod
    def read(cls, path: Path, cap_mb: float) -> "Ledger":
        data = read_json(path) if path.exists() else {"carries": []}
        entries = data.get("carries") if isinstance(data, dict) else None
        if not isinstance(entries, list) or not all(isinstance(e, dict) and isinstance(e.get("bytes"), int)
                                                    for e in entries):
            raise RunError(f"{path} is not a carry ledger (a JSON object with a list of carries)")
        return cls(path, int(cap_mb * 1e6), entries)

    @property
    def total(self) -> int:
        return sum(e["bytes"] for e in self.entries)

    def write(self) -> None:
        write_json_atomic(self.path, {"cap_bytes": self.cap_bytes, "total_bytes": self.total, "carries": self.entries})


def regular_bytes(path: Path) -> bytes:
    """The bytes of a regular file, opened without following a link (runs/paths.py `open_regular`: a FIFO or
    device is refused, never read)."""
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


def run_folders(sweep_dir: Path) -> list[Path]:
    """The run folders directly in a sweep (or records) folder: real folders with a config.json, by name."""
    if not sweep_dir.is_dir() or sweep_dir.is_symlink():
        raise ConfigError(f"{sweep_dir} is not a folder")
    return [p for p in sorted(sweep_dir.iterdir())
            if p.is_dir() and not p.is_symlink() and not p.name.startswith(".") and (p / "config.json").is_file()]


def _state(run: Path) -> RunStatus:
    return RunStatus.read_or_empty(RunPaths(run).status, lambda text: None, "")


def _published_policy(staging: Path, run: Path) -> tuple[dict[str, bytes], Optional[int]]:
    """({policy.pt, policy.json: bytes} of `run`'s latest checkpoint, its step), or ({}, None) without one.

    A finished record keeps it; a carried run has its checkpoint instead (the policy is in there)."""
    store = CheckpointStore(run)
    if not store.checkpoints():
        return {}, None
    loaded = store.load_first(store.candidates("latest", lambda text: None), with_buffer=False,
                              warn=lambda text: None)
    meta = loaded.record()
    folder = staging / ".policy"
    folder.mkdir()
    publish_policy(folder, loaded.tensors["agent"], meta.step, meta.episode, loaded.path.name)
    files = {name: (folder / name).read_bytes() for name in (POLICY_FILE, POLICY_META)}
    shutil.rmtree(folder)
    return files, meta.step


def _carry_into(run: Path, previous: Optional[Path]) -> dict[str, bytes]:
    """The files of `run`'s latest complete checkpoint and its segments, by relative path (segments reused
    from the previous carry of the run where it has them: a segment's name fixes its content)."""
    paths = RunPaths(run)
    checkpoint = CheckpointStore(run).checkpoints()[-1]
    files = {f"checkpoints/{checkpoint.name}/{name}": regular_bytes(paths.checkpoint_file(checkpoint, name))
             for name in CHECKPOINT_FILES}
    files["checkpoints/latest"] = (checkpoint.name + "\n").encode()
    segments = read_json(paths.checkpoint_file(checkpoint, "meta.json")).get("buffer_segments", [])
    for seg in segments:
        if not isinstance(seg, str) or not is_segment_name(seg):
            raise RunError(f"{checkpoint}/meta.json names {seg!r}, not a buffer segment")
        old = previous / "checkpoints" / "buffer" / seg if previous is not None else None
        files[f"checkpoints/buffer/{seg}"] = (regular_bytes(old) if old is not None and old.is_file()
                                              else compact_segment(regular_bytes(paths.segment(seg))))
    return files


def _write_tree(root: Path, files: dict[str, bytes]) -> None:
    for rel, data in files.items():
        target = root / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(target, data)


def _new_bytes(files: dict[str, bytes], previous: Optional[Path]) -> int:
    """Bytes git would add for `files` over the record already in the repository (same path, same bytes: 0)."""
    total = 0
    for rel, data in files.items():
        old = previous / rel if previous is not None else None
        if old is not None and old.is_file() and not old.is_symlink() and old.read_bytes() == data:
            continue
        total += stored_size(data)
    return total


def save_records(sweep_dir: Path, records_dir: Path, ledger_path: Path, cap_mb: float = DEFAULT_CAP_MB,
                 say: Say = print, finished_only: bool = False) -> int:
    """Record every finished run of `sweep_dir` and carry every unfinished one (module docstring); exit code."""
    runs = run_folders(sweep_dir)
    records_dir.mkdir(parents=True, exist_ok=True)
    if records_dir.is_symlink():
        raise ConfigError(f"{records_dir} is a symbolic link; records are written into a real folder only")
    ledger = Ledger.read(ledger_path, cap_mb)
    failed = 0
    for run in runs:
        target = records_dir / run.name
        if target.is_symlink() or (target.exists() and not target.is_dir()):
            say(f"refused {run.name}: {target} is not a plain folder; nothing written")
            failed += 1
            continue
        state = _state(run).get("state")
        previous = target if target.is_dir() else None
        if previous is not None and _state(previous).get("state") == "finished":
            same = all(regular_bytes(run / f) == regular_bytes(previous / f) for f in RECORD_FILES)
            say(f"kept {run.name} (finished record already there)" if same else
                f"refused {run.name}: its finished record in {records_dir} differs; nothing overwritten")
            failed += 0 if same else 1
            continue
        if previous is not None and not same_run(previous, run):
            say(f"refused {run.name}: the record in {records_dir} has another config.json; nothing overwritten")
            failed += 1
            continue
        files = {f: regular_bytes(run / f) for f in RECORD_FILES}
        staging = records_dir / f".{run.name}.tmp-{secrets.token_hex(3)}"
        staging.mkdir()
        try:
            policy, step = _published_policy(staging, run)
            if state != "finished" and (step is None or finished_only):
                say(f"left out {run.name}: unfinished and " + ("--finished-only" if step is not None else
                                                               "without a checkpoint yet, nothing to carry"))
                continue
            if state == "finished":
                files.update(policy)
                action = "saved"
            else:
                carried = _carry_into(run, previous)
                added = _new_bytes({**files, **carried}, previous)
                if ledger.total + added > ledger.cap_bytes:
                    files.update(policy)
                    action = (f"saved without state: carrying it would bring the carries to "
                              f"{(ledger.total + added) / 1e6:.1f} MB, over the cap of {ledger.cap_bytes / 1e6:.0f} MB "
                              f"({ledger_path}); it restarts from step 0 later")
                else:
                    files.update(carried)
                    ledger.entries.append({"run": run.name, "records": str(records_dir), "step": step,
                                           "bytes": added, "at": now_iso(), "cpu": _cpu_of(run)})
                    action = f"carried at step {step} ({added / 1e6:.1f} MB added, {ledger.total / 1e6:.1f} MB in all)"
            _write_tree(staging, files)
            _replace(staging, target)
            if action.startswith("carried"):
                ledger.write()
            say(f"{action}: {run.name}" if action.startswith(("carried", "saved without")) else f"saved {run.name}")
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    return 1 if failed else 0


def same_run(a: Path, b: Path) -> bool:
    """Do two run folders hold the same run: its env, seed and every algorithm field (resume may change the
    others)? A config.json that cannot be read as a run's (damaged, newer) is no match."""
    try:
        left, right = run_config_record(a)[1], run_config_record(b)[1]
    except RunError:
        return False
    return not algorithm_differences(left.to_json(), right)


def _step(run: Path) -> int:
    step = _state(run).get("step")
    return step if is_integer(step) else -1


def _cpu_of(run: Path) -> Optional[str]:
    sessions = _state(run).get("sessions") or []
    return (sessions[-1].get("machine") or {}).get("cpu") if sessions and isinstance(sessions[-1], dict) else None


def _replace(staging: Path, target: Path) -> None:
    """Put the complete `staging` folder at `target`: the old record moves aside first and goes last."""
    old = None
    if target.exists():
        old = target.with_name(f".{target.name}.old-{secrets.token_hex(3)}")
        os.rename(target, old)
    os.rename(staging, target)
    if old is not None:
        shutil.rmtree(old)


def restore_records(records_dir: Path, sweep_dir: Path, say: Say = print) -> int:
    """Copy every record into `sweep_dir` (a carried one with its checkpoint); exit code."""
    records = run_folders(records_dir)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    failed = 0
    for record in records:
        target = sweep_dir / record.name
        if target.exists() or target.is_symlink():
            usable = (target.is_dir() and not target.is_symlink() and (target / "config.json").is_file()
                      and same_run(target, record) and _step(target) >= _step(record))
            say(f"kept {target} (already there, at step {_step(target)})" if usable else
                f"left {target} alone: it is not this record's run at or past step {_step(record)}")
            failed += 0 if usable else 1
            continue
        files = {str(p.relative_to(record)): regular_bytes(p) for p in sorted(record.rglob("*"))
                 if not p.is_dir() or p.is_symlink()}
        checkpoints = [rel.split("/")[1] for rel in files if rel.startswith("checkpoints/step-")]
        if any(not is_checkpoint_name(name) for name in checkpoints):
            raise RunError(f"{record}/checkpoints holds a folder that is not a checkpoint")
        staging = sweep_dir / f".{record.name}.tmp-{secrets.token_hex(3)}"
        try:
            _write_tree(staging, files)
            os.rename(staging, target)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        say(f"restored {record.name}" + (f" (carried, resumes from {checkpoints[0]})" if checkpoints else ""))
    return 1 if failed else 0


__all__ = ["DEFAULT_CAP_MB", "Ledger", "restore_records", "run_folders", "same_run", "save_records"]
