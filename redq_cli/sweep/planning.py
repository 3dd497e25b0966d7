"""A sweep's plan (start, resume, skip or restart each run, from its folder) and its
manifest.json."""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.field_roles import algorithm_differences
from redq_cli.errors import RunError
from redq_cli.formatting import now_iso
from redq_cli.runs.durable import numbered_path, write_json_atomic
from redq_cli.runs.folders import default_run_name
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.reading import read_json, read_run_config
from redq_cli.runs.records import RunStatus


@dataclass
class PlannedRun:
    name: str
    config: RunConfig
    action: str  # start | resume | skip | restart (a folder without any checkpoint is set aside)
    done_step: int = 0


def plan_sweep(sweep_dir: Path, configs: list[RunConfig], warn=print) -> list[PlannedRun]:
    """Decide per run: skip (finished), resume (checkpoint), start (no folder) or restart (no
    checkpoint).

    A run folder whose records are damaged is planned as "damaged": named with
    the reason, left untouched, and the other runs go ahead.
    """
    plan = []
    for cfg in configs:
        name = default_run_name(cfg)
        run_dir = sweep_dir / name
        if run_dir.is_symlink():  # a run elsewhere: a sweep trains only the runs in its own folder
            warn(
                f"warning: leaving {run_dir} alone: it is a symbolic link "
                f"(to {os.readlink(run_dir)}); a sweep trains only the run folders inside it"
            )
            plan.append(PlannedRun(name, cfg, "damaged"))
            continue
        if not run_dir.exists():
            plan.append(PlannedRun(name, cfg, "start"))
            continue
        if not (run_dir / "config.json").exists():
            raise RunError(
                f"{run_dir} exists but is not a run folder; move it away or pick another --name"
            )
        try:
            plan.append(_plan_existing(run_dir, name, cfg, warn))
        except (RunError, ConfigError) as exc:
            warn(f"warning: leaving damaged run {run_dir} alone: {exc}")
            plan.append(PlannedRun(name, cfg, "damaged"))
    return plan


def _plan_existing(run_dir: Path, name: str, cfg: RunConfig, warn) -> PlannedRun:
    paths = RunPaths(run_dir)
    diffs = algorithm_differences(read_run_config(run_dir).to_json(), cfg)
    if diffs:
        raise RunError(
            f"{run_dir} was trained with different {', '.join(diffs)} than this sweep asks for; "
            "use another --name for a different grid"
        )
    status = RunStatus.read_or_empty(paths.status, warn, "deciding from the checkpoints alone")
    step = int(status.get("step") or 0)
    if status.get("state") == "finished" and step >= cfg.steps:
        return PlannedRun(name, cfg, "skip", step)
    if paths.complete_checkpoints():
        return PlannedRun(name, cfg, "resume", step)
    return PlannedRun(name, cfg, "restart")


RUNNABLE = ("start", "resume", "restart")  # plan actions that start a job
PLANNED_STATUS = {
    "skip": "skipped",
    "damaged": "damaged",
}  # status of the rest before the sweep runs


def set_aside(run_dir: Path) -> Path:
    """Move a run folder that has no checkpoint (nothing to resume) to .discarded/, never deleting
    it."""
    target_root = RunPaths(run_dir.parent).folder(
        ".discarded"
    )  # inside the sweep folder, never through a link
    target = numbered_path(target_root, f"{run_dir.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    shutil.move(str(run_dir), str(target))
    return target


# ---------------------------------------------------------------------------- the manifest


def read_manifest(sweep_dir: Path) -> Optional[dict[str, Any]]:
    """The sweep's manifest.json from an earlier invocation, checked before anything uses it, or
    None.

    A damaged one (not JSON, not an object, runs that are not records with a name) is refused with
    one line (exit 2), left as it is for the user to look at.
    """
    path = RunPaths(sweep_dir).file("manifest.json")
    if not path.exists():
        return None
    data = read_json(path)
    runs = data.get("runs", []) if isinstance(data, dict) else None
    if not isinstance(runs, list) or not all(
        isinstance(r, dict) and isinstance(r.get("name"), str) for r in runs
    ):
        raise RunError(
            f"{path} is damaged (expected an object whose runs are records with a name); move it "
            "away to start the sweep's manifest again"
        )
    return data


def write_manifest(
    sweep_dir: Path, header: dict[str, Any], rows: dict[str, dict[str, Any]]
) -> None:
    write_json_atomic(
        sweep_dir / "manifest.json",
        {**header, "updated_at": now_iso(), "runs": list(rows.values())},
    )


def manifest_rows(
    plan: list[PlannedRun], previous: Optional[dict[str, Any]]
) -> dict[str, dict[str, Any]]:
    rows: dict[str, dict[str, Any]] = {}
    for p in plan:
        c = p.config
        rows[p.name] = {
            "name": p.name,
            "experiment_id": c.experiment_id,
            "env_id": c.env_id,
            "seed": c.seed,
            "steps": c.steps,
            "action": p.action,
            "status": {"skip": "finished", "damaged": "damaged"}.get(p.action, "pending"),
            "step": p.done_step,
            "last100": None,
            "error": None,
        }
    for old in (previous or {}).get(
        "runs", []
    ):  # runs of an earlier, different grid under the same name
        rows.setdefault(old["name"], {**old, "action": "not in this grid"})
    return rows
