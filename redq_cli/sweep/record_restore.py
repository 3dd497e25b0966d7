"""`redq records restore RECORDS --to SWEEP`: every record put back into a sweep folder.

The records folder is recovered first (sweep/record_folder.py: what an interrupted save left is
finished or rolled back, under the folder's lock). Each entry of it is restored or named: a record
that is incomplete, a link, a file or no record at all is refused by name, a run already in the
sweep folder is kept when it is this record's run at or past its step, and the command exits 1 at
the end when any was refused. A record is copied file by file as plain files (links and FIFOs
refused, exit 2) under a hidden name and renamed into place, without its manifest. A carry's
replay files become the buffer segments they were made from, each episode replayed and checked
against its sha256 first (sweep/replay_rebuild.py); one that differs refuses the record.
"""

from __future__ import annotations

import os
import secrets
import shutil
import sys
from pathlib import Path
from typing import Callable, Optional

from redq_cli.checks import is_integer
from redq_cli.errors import ConfigError, RunError
from redq_cli.runs.lock import folders_locked
from redq_cli.runs.paths import is_checkpoint_name
from redq_cli.runs.published import POLICY_META
from redq_cli.runs.reading import read_json
from redq_cli.sweep.record_files import regular_bytes, write_tree
from redq_cli.sweep.record_folder import (
    MANIFEST,
    name_problem,
    record_entries,
    record_problem,
    recover,
    refuse_overlap,
    run_step,
    same_run,
)
from redq_cli.sweep.replay_rebuild import NotRebuilt, rebuilt_buffer

Say = Callable[[str], None]


def _complain(text: str) -> None:
    print(f"error: {text}", file=sys.stderr)


def restore_records(
    records_dir: Path, sweep_dir: Path, say: Say = print, complain: Say = _complain
) -> int:
    """Copy every record into `sweep_dir` (a carried one with its checkpoint); the exit code."""
    record_entries(records_dir)
    refuse_overlap(records_dir, sweep_dir, "records restore")
    if sweep_dir.is_symlink() or (os.path.lexists(sweep_dir) and not sweep_dir.is_dir()):
        raise ConfigError(f"--to {sweep_dir} is not a folder")
    failed = []
    with folders_locked(records_dir):
        recover(records_dir, say)
        records = record_entries(records_dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        for record in records:
            if not _restore_one(record, sweep_dir, say):
                failed.append(record.name)
    if failed:
        complain(
            f"{len(failed)} of {len(records)} records not restored ({', '.join(failed)}): see above"
        )
    return 1 if failed else 0


def _restore_one(record: Path, sweep_dir: Path, say: Say) -> bool:
    """Restore one record (restore_records); False when it was refused or left alone (and named)."""
    problem = record_problem(record) or name_problem(record.name)
    if problem:
        say(f"refused {record.name}: {problem}; not restored")
        return False
    target = sweep_dir / record.name
    if target.exists() or target.is_symlink():
        usable = (
            target.is_dir()
            and not target.is_symlink()
            and (target / "config.json").is_file()
            and same_run(target, record)
            and run_step(target) >= run_step(record)
        )
        say(
            f"kept {target} (already there, at step {run_step(target)})"
            if usable
            else f"left {target} alone: it is not this record's run at or past step "
            f"{run_step(record)}"
        )
        return usable
    files = {
        str(p.relative_to(record)): regular_bytes(p)
        for p in sorted(record.rglob("*"))
        if (not p.is_dir() or p.is_symlink()) and str(p.relative_to(record)) != MANIFEST
    }
    checkpoints = [rel.split("/")[1] for rel in files if rel.startswith("checkpoints/step-")]
    if any(not is_checkpoint_name(name) for name in checkpoints):
        raise RunError(f"{record}/checkpoints holds a folder that is not a checkpoint")
    try:  # before anything is written: a buffer that does not rebuild exactly is never resumed
        files = rebuilt_buffer(files, record, say)
    except NotRebuilt as exc:
        say(f"refused {record.name}: {exc}; not restored")
        return False
    staging = sweep_dir / f".{record.name}.restore-{secrets.token_hex(3)}"
    try:
        write_tree(staging, files)
        os.rename(staging, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    policy = _policy_step(record)
    carried = f" (carried, resumes from {checkpoints[0]})" if checkpoints else ""
    said = f" (policy of step {policy})" if policy is not None else ""
    say(f"restored {record.name}{carried}{said}")
    return True


def _policy_step(record: Path) -> Optional[int]:
    meta = record / POLICY_META
    try:
        step = read_json(meta).get("step") if meta.is_file() and not meta.is_symlink() else None
    except (RunError, AttributeError):
        return None
    return step if is_integer(step) else None


__all__ = ["restore_records"]
