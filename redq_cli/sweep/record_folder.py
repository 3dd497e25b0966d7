"""One record folder: where it may be written, how it is published whole, and when it is complete.

- *Never where it is read.* A save or restore whose destination is, contains or lies inside its
  source (links resolved) is refused before anything is written (`refuse_overlap`).
- *Published whole.* A record is written complete under `.<name>.stage-<hex>` and published with one
  rename. An existing record is first renamed to `.<name>.aside-<hex>` (same hex); after the new one
  is in place, whatever the old one held that a save does not write (videos, frames, eval results,
  notes) moves into the new one, and only then is the set-aside folder removed.
- *Recovered.* A kill can leave those folders behind. The next command over the records folder
  (`recover`) finishes or rolls back each, and names it: a set-aside folder means its stage was
  complete, so the stage is published (if it is not already) and the set-aside folder's own files
  moved over; a stage alone was never published and is removed.
- *Complete.* `record_problem` says what a record lacks: every file its manifest (record.json)
  lists, or for a record written before manifests, config.json, status.json, both CSVs and policy.pt
  beside a policy.json. Every reader of records refuses an incomplete one by name.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path
from typing import Callable, Optional

from redq_cli.algo.field_roles import algorithm_differences
from redq_cli.checks import is_integer
from redq_cli.errors import ConfigError, RunError
from redq_cli.runs.reading import read_json, run_config_record
from redq_cli.runs.records import RunStatus

RECORD_FILES = ("config.json", "status.json", "episodes.csv", "evals.csv")
MANIFEST = "record.json"
# The entries of a record that a save writes; everything else in a record folder is the user's.
SAVE_WRITES = frozenset(RECORD_FILES + ("policy.pt", "policy.json", MANIFEST, "checkpoints"))
MAX_NAME_BYTES = 200  # room for the ".<name>.aside-<hex>" form within a file name's 255 bytes
_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?P<kind>stage|aside)-(?P<tag>[0-9a-f]{6})$")
Say = Callable[[str], None]


def refuse_overlap(source: Path, destination: Path, command: str) -> None:
    """ConfigError when `destination` is, contains or lies inside `source` (links resolved)."""
    src, dst = Path(os.path.realpath(source)), Path(os.path.realpath(destination))
    if src == dst:
        how = "is"
    elif src in dst.parents:
        how = "lies inside"
    elif dst in src.parents:
        how = "contains"
    else:
        return
    raise ConfigError(
        f"{command}: the destination {destination} {how} the source {source}; "
        "a command never writes where it reads; nothing written"
    )


def name_problem(name: str) -> Optional[str]:
    size = len(os.fsencode(name))
    return (
        f"its name is {size} bytes, more than a record's {MAX_NAME_BYTES}"
        if size > MAX_NAME_BYTES
        else None
    )


def stage_path(folder: Path, name: str, tag: str) -> Path:
    return folder / f".{name}.stage-{tag}"


def aside_path(folder: Path, name: str, tag: str) -> Path:
    return folder / f".{name}.aside-{tag}"


def publish_record(stage: Path, target: Path, tag: str) -> None:
    """Put the complete `stage` at `target`, replacing the record there (module docstring)."""
    if target.exists():
        os.rename(target, aside_path(target.parent, target.name, tag))
    os.rename(stage, target)
    _finish_aside(aside_path(target.parent, target.name, tag), target)


def _finish_aside(aside: Path, target: Path) -> None:
    """Move the set-aside record's own entries (the user's) into `target`, then remove it."""
    if not aside.exists():
        return
    for entry in sorted(aside.iterdir()):
        if entry.name not in SAVE_WRITES and not os.path.lexists(target / entry.name):
            os.rename(entry, target / entry.name)
    shutil.rmtree(aside)


def recover(folder: Path, say: Say) -> None:
    """Finish or roll back what an interrupted save left in `folder` (module docstring), naming
    each."""
    if not folder.is_dir():
        return
    leftovers = [(m, folder / m.string) for m in map(_LEFTOVER.match, os.listdir(folder)) if m]
    asides = {(m["name"], m["tag"]) for m, _ in leftovers if m["kind"] == "aside"}
    for m, path in sorted(leftovers, key=lambda item: item[0]["kind"] != "aside"):
        if path.is_symlink() or not path.is_dir():
            continue
        name, tag, target = m["name"], m["tag"], folder / m["name"]
        if m["kind"] == "aside":
            stage = stage_path(folder, name, tag)
            if not os.path.lexists(target) and stage.is_dir():
                os.rename(stage, target)
            if not os.path.lexists(target):  # no new record to finish: the old one goes back
                os.rename(path, target)
                say(
                    f"recovered {name}: an interrupted save left it set aside as {path.name}; "
                    "put back"
                )
                continue
            _finish_aside(path, target)
            say(f"recovered {name}: finished the save an interruption left ({path.name})")
        elif (name, tag) not in asides and path.exists():
            shutil.rmtree(path)
            say(
                f"recovered {name}: removed {path.name}, the unpublished stage of an "
                "interrupted save"
            )


def record_problem(record: Path) -> Optional[str]:
    """What makes `record` incomplete or unreadable (a phrase), or None for a complete record."""
    if record.is_symlink():
        return "it is a symbolic link; records are real folders"
    if not record.is_dir():
        return "it is not a folder"
    manifest = record / MANIFEST
    try:
        if manifest.is_symlink():
            return f"its {MANIFEST} is a symbolic link"
        if manifest.exists():
            listed = read_json(manifest).get("files")
            if not isinstance(listed, list) or not all(isinstance(f, str) for f in listed):
                return f"its {MANIFEST} does not list its files"
            needed = listed
        else:  # a record saved before manifests
            policy = ["policy.pt"] if (record / "policy.json").exists() else []
            needed = list(RECORD_FILES) + policy
        missing = [f for f in needed if not _present(record, f)]
        if missing:
            return "it lacks " + ", ".join(missing)
        status = record / "status.json"  # a link: refused when the record is copied, never followed
        if not status.is_symlink() and not isinstance(read_json(status), dict):
            return "its status.json is not a JSON object"
    except (RunError, AttributeError) as exc:
        return str(exc) if isinstance(exc, RunError) else f"its {MANIFEST} is not a JSON object"
    return None


def _present(record: Path, relative: str) -> bool:
    """Is `relative` there as a file? (A link or FIFO counts: copying it is refused later, by
    name.)"""
    parts = Path(relative).parts
    if not parts or ".." in parts or Path(relative).is_absolute():
        return False
    path = record.joinpath(*parts)
    return os.path.lexists(path) and (path.is_symlink() or not path.is_dir())


def same_run(a: Path, b: Path) -> bool:
    """Do two run folders hold the same run: its env, seed and every algorithm field (resume may
    change the others)? A config.json that cannot be read as a run's (damaged, newer) is no
    match."""
    try:
        left, right = run_config_record(a)[1], run_config_record(b)[1]
    except RunError:
        return False
    return not algorithm_differences(left.to_json(), right)


def run_step(run: Path) -> int:
    """The step status.json records, or -1 (none, or status.json damaged)."""
    step = RunStatus.read_or_empty(run / "status.json", lambda text: None, "").get("step")
    return step if is_integer(step) else -1


def record_entries(folder: Path) -> list[Path]:
    """Every entry of a records folder a reader must account for: all but hidden names, by name."""
    if not folder.is_dir() or folder.is_symlink():
        raise ConfigError(f"{folder} is not a folder")
    return [p for p in sorted(folder.iterdir()) if not p.name.startswith(".")]


__all__ = [
    "MANIFEST",
    "RECORD_FILES",
    "SAVE_WRITES",
    "name_problem",
    "publish_record",
    "record_entries",
    "record_problem",
    "recover",
    "refuse_overlap",
    "run_step",
    "same_run",
    "stage_path",
]
