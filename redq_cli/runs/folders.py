"""Run folders: their names, creating one that is never an existing folder, and finding runs under a
folder."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

from redq_cli.algo.envs import short_name
from redq_cli.errors import RunError
from redq_cli.runs.durable import numbered_path
from redq_cli.runs.paths import folder_name_problem


def runs_dir_problem(runs_dir: Path) -> str | None:
    """Why run folders cannot be created under `runs_dir`, or None (checked before anything is
    built)."""
    runs_dir = Path(runs_dir)
    existing = runs_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"--runs-dir {runs_dir}: {existing} is a file, not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"--runs-dir {runs_dir}: {existing} is not writable"
    return None


def check_folder_name(name: str, flag: str = "--name") -> str:
    """`name` if it can be a run or sweep folder (one path component), else RunError (exit 2)."""
    problem = folder_name_problem(name)
    if problem:
        raise RunError(f"{flag} {problem}")
    return name


def _made_folder(path: Path) -> bool:
    try:
        path.mkdir()
    except FileExistsError:
        return False
    return True


def default_run_name(cfg) -> str:
    """A run's folder name unless --name gives one: `<expid>-<Env>-s<seed>`, e.g.
    SAC_alpha0.2-LunarLander-s0."""
    return f"{cfg.experiment_id}-{short_name(cfg.env_id)}-s{cfg.seed}"


def check_run_target(runs_dir: Path, name: Optional[str]) -> None:
    """RunError (exit 2) unless a run folder `name` (when given) can be created under `runs_dir`.

    Checked before anything is built (the command line checks it before torch loads), and again
    when the folder is made.
    """
    if name is not None:
        check_folder_name(name)
    problem = runs_dir_problem(runs_dir)
    if problem:
        raise RunError(problem)


def unique_run_dir(runs_dir: Path, name: str) -> Path:
    """Create and return runs_dir/name, or name-1, name-2, ... : never an existing folder.

    The folder is claimed by creating it, so two processes starting the same name get two folders.
    """
    runs_dir = Path(runs_dir)
    check_run_target(runs_dir, name)
    runs_dir.mkdir(parents=True, exist_ok=True)
    return numbered_path(runs_dir, name, claim=_made_folder)


def is_run_dir(path: Path) -> bool:
    return (Path(path) / "config.json").is_file()


def require_run_dir(path: Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise RunError(f"{path} does not exist")
    if not is_run_dir(path):
        raise RunError(f"{path} is not a run folder (no config.json)")
    return path


def find_run_dirs(root: Path) -> list[Path]:
    """`root` itself if it is a run folder, else every run folder below it (sweeps included).

    Folders whose name starts with a dot (e.g. a sweep's `.discarded/`) and
    anything inside `checkpoints/` are not runs.
    """
    root = Path(root)
    if not root.exists():
        raise RunError(f"{root} does not exist")
    if is_run_dir(root):
        return [root]
    if not root.is_dir():
        raise RunError(f"{root} is neither a run folder nor a folder of runs")
    found = []
    for cfg in root.rglob("config.json"):
        parts = cfg.parent.relative_to(root).parts
        if any(p.startswith(".") or p == "checkpoints" for p in parts):
            continue
        found.append(cfg.parent)
    return sorted(found)


def find_latest_run(runs_dir: Path) -> Path:
    """The run folder under runs_dir (searched like `find_run_dirs`, e.g. inside sweeps) updated
    last."""
    runs_dir = Path(runs_dir)
    runs = find_run_dirs(runs_dir) if runs_dir.is_dir() else []
    if not runs:
        raise RunError(f"no runs found under {runs_dir}/ (train one with `redq train lunar`)")

    def updated(run: Path) -> float:
        files = [
            run / "episodes.csv",
            run / "evals.csv",
            run / "config.json",
            run / "checkpoints" / "latest",
        ]
        return max((f.lstat().st_mtime for f in files if f.exists()), default=0.0)

    return max(runs, key=updated)
