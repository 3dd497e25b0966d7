"""The run folders redq only reads, and where the outputs of reading one go instead.

`redq eval`, `render` and `plot` write their outputs (eval_results.jsonl, videos/, frames/,
curves.png) into the run folder they read, unless that folder is read-only to the tool:

- a published record: a folder holding a published policy (policy.json, runs/published.py), or a
  finished run kept without checkpoints/ (what `redq records save` keeps; training always ends
  with a checkpoint, so only a record looks like this). Records sit in a repository
  (docs/results/), and reading one must leave the tree as committed;
- a folder that is not writable: one this process cannot write (os.access, which also sees a
  read-only mount, for root too), or one without any write permission bit. Root passes every
  permission check, so for root only the bits say that someone ran `chmod a-w` to keep the
  folder as it is.

Their outputs go to redq-output/<folder name>/ under the current folder instead, with the same
layout, and the command says so on one line; `--out` sends them anywhere else.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Callable, Optional

from redq_cli.errors import RunError
from redq_cli.runs.folders import find_run_dirs
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.reading import read_json

OUTPUT_ROOT = Path("redq-output")  # relative: under the folder the command runs in
# runs/published.py's POLICY_META, named again: that module loads torch, which `redq plot` and the
# torch-free start (`redq --help`) never import (tests/test_read_only_runs.py checks the two agree).
POLICY_MARKER = "policy.json"
ANY_WRITE_BIT = stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH


def is_published_record(run_dir: Path) -> bool:
    """A folder holding a published policy, or a finished run kept without its checkpoints."""
    run_dir = Path(run_dir)
    if RunPaths(run_dir).file(POLICY_MARKER).is_file():
        return True
    if os.path.lexists(run_dir / "checkpoints"):
        return False
    try:
        status = read_json(RunPaths(run_dir).status)
    except RunError:  # no status.json, or a damaged one: nothing says the run finished
        return False
    return isinstance(status, dict) and status.get("state") == "finished"


def is_writable_folder(folder: Path) -> bool:
    """The process may create files in `folder`, and its mode lets someone write there."""
    try:
        mode = Path(folder).stat().st_mode
    except OSError:
        return False
    return bool(mode & ANY_WRITE_BIT) and os.access(folder, os.W_OK | os.X_OK)


def read_only_reason(folder: Path) -> Optional[str]:
    """Why the tool must not write into `folder` (a run, or a folder of runs); None when it may."""
    folder = Path(folder)
    if is_published_record(folder):
        return "a published record"
    if folder.is_dir() and any(is_published_record(run) for run in find_run_dirs(folder)):
        return "a folder of published records"
    if not is_writable_folder(folder):
        return "not writable"
    return None


def outputs_home(folder: Path, note: Callable[[str], None] = print) -> Path:
    """Where the outputs of reading `folder` go by default: `folder` itself, or, when it is
    read-only to the tool, OUTPUT_ROOT/<its name> (and `note` says so, once)."""
    folder = Path(folder)
    reason = read_only_reason(folder)
    if reason is None:
        return folder
    home = OUTPUT_ROOT / folder.resolve().name
    note(
        f"note: {folder} is {reason}, which redq only reads; "
        f"its outputs go to {home}/ (or give --out)"
    )
    return home


def writable_dir(folder: Path) -> Path:
    """Create `folder` if needed; RunError (exit 2) unless it can then take new files."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunError(f"cannot create output folder {folder}: {exc.strerror or exc}") from None
    if not is_writable_folder(folder):
        raise RunError(f"output folder {folder} is not writable")
    return folder
