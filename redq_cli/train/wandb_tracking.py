"""Weights & Biases tracking: one more listener of the trainer's events (`--track`, `[track]`).

It logs TensorBoard's scalars under the same tags (train/tracking.py), the run's config and the
--video-every videos, each against `global_step`, the env step. The W&B run id is kept in
<run>/wandb.json, so `redq resume` continues the same W&B run. wandb is imported only with --track;
a missing package or a failing service is one warning line, and training goes on without W&B.
"""

from __future__ import annotations

import atexit
import json
import os
import secrets
import string
from pathlib import Path
from typing import Any, Callable, Optional

from redq_cli.errors import ConfigError, Warn, describe, warn_stderr
from redq_cli.runs.durable import write_json_atomic
from redq_cli.runs.paths import RunPaths
from redq_cli.train.events import TrainEvents
from redq_cli.train.tracking import episode_scalars, eval_scalars, training_scalars

WANDB_RECORD = "wandb.json"  # {"id", "project", "entity"} of the W&B run this run folder logs to
WANDB_SUBDIR = "wandb"  # wandb's own files (offline runs included), unless WANDB_DIR says elsewhere
DEFAULT_PROJECT = "redq-cli"
INSTALL_HINT = "pip install -e '.[track]'"
STEP_METRIC = "global_step"
NOT_IN_NAMES = "/\\#?%:"  # characters W&B refuses in project and entity names
ID_ALPHABET = string.ascii_lowercase + string.digits  # W&B's own run ids are 8 of these


def check_wandb_names(track: bool, project: Optional[str], entity: Optional[str]) -> None:
    """Bad --wandb-project-name / --wandb-entity: a ConfigError before anything starts (exit 2)."""
    for flag, value in (("--wandb-project-name", project), ("--wandb-entity", entity)):
        if value is None:
            continue
        if not track:
            raise ConfigError(f"{flag} applies with --track only")
        if not value.strip() or any(c in value for c in NOT_IN_NAMES):
            raise ConfigError(f"{flag} {value!r}: give a non-empty name without {NOT_IN_NAMES}")


def tracked_before(run_dir: Path) -> bool:
    """Whether a session of this run logged to W&B (so a plain `redq resume` goes on doing so)."""
    return RunPaths(run_dir).file(WANDB_RECORD).is_file()


def tracking_listener(
    project: Optional[str] = None,
    entity: Optional[str] = None,
    quiet: bool = False,
    warn: Warn = warn_stderr,
) -> Optional["WandbEvents"]:
    """The W&B listener of a session with --track, or None, after one warning, without wandb."""
    try:
        import wandb  # noqa: F401 - only with --track: it takes seconds to import
    except Exception as exc:  # noqa: BLE001 - missing or broken: never the end of a run
        warn(
            f"warning: W&B tracking (--track) needs the wandb package ({INSTALL_HINT}; "
            f"{describe(exc)}); training goes on without it"
        )
        return None
    return WandbEvents(project, entity, quiet, warn)


def read_record(run_dir: Path, warn: Warn) -> dict[str, Any]:
    """<run>/wandb.json as a dict; missing is {}, damaged is {} after a warning (a new W&B run)."""
    path = RunPaths(run_dir).file(WANDB_RECORD)
    if not path.is_file():
        return {}
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(record, dict) and isinstance(record.get("id"), str) and record["id"]:
            return record
    except (OSError, ValueError):
        pass
    warn(f"warning: {path} is damaged; this session logs to a new W&B run")
    return {}


class WandbEvents(TrainEvents):
    """Logs each event to one W&B run; the first failure ends the tracking, with one warning."""

    def __init__(
        self,
        project: Optional[str] = None,
        entity: Optional[str] = None,
        quiet: bool = False,
        warn: Warn = warn_stderr,
    ) -> None:
        self.project, self.entity, self.quiet, self.warn = project, entity, quiet, warn
        self.run = None

    def _guarded(self, what: str, action: Callable[[], None]) -> None:
        try:
            action()
        except Exception as exc:  # noqa: BLE001 - a tracking service must never stop training
            self.warn(f"warning: W&B tracking stopped ({what}: {describe(exc)}); training goes on")
            self.run = None

    def _log(self, tagged: dict[str, Any], step: int) -> None:
        values = {tag: value for tag, value in tagged.items() if value is not None}
        if self.run is not None and values:
            self._guarded("log", lambda: self.run.log({**values, STEP_METRIC: int(step)}))

    def run_started(self, run_dir: Path, cfg, start_step: int) -> None:
        self._guarded("start", lambda: self._start(Path(run_dir), cfg))

    def _start(self, run_dir: Path, cfg) -> None:
        import wandb

        from redq_cli.algo.envs import short_name

        record = read_record(run_dir, self.warn)
        run_id = record.get("id") or "".join(secrets.choice(ID_ALPHABET) for _ in range(8))
        # A resumed run stays in its project; a new one takes the flag, WANDB_PROJECT, or ours.
        project = (
            record.get("project")
            or self.project
            or os.environ.get("WANDB_PROJECT")
            or DEFAULT_PROJECT
        )
        entity = record.get("entity") or self.entity  # None: wandb's (WANDB_ENTITY, the login's)
        # wandb writes into <dir>/wandb/: the run folder's own wandb/, checked not to lead outside.
        own = None if os.environ.get("WANDB_DIR") else RunPaths(run_dir).folder(WANDB_SUBDIR)
        group = f"{cfg.experiment_id}-{short_name(cfg.env_id)}"  # the run's seeds side by side
        # console="off": wandb leaves stdout alone, so the live display keeps the terminal; with
        # --quiet, wandb says nothing either (silent), else only where its files go (quiet);
        # allow_val_change: a resume may change --steps and the other resume-safe settings.
        settings = wandb.Settings(console="off", quiet=True, silent=self.quiet)
        try:
            self.run = wandb.init(
                project=project,
                entity=entity,
                id=run_id,
                resume="allow",
                name=run_dir.name,
                group=group,
                config=cfg.to_json(),
                allow_val_change=True,
                settings=settings,
                dir=None if own is None else str(own.parent),
            )
        except BaseException:
            wandb.teardown()  # no service left behind with this session's settings
            raise
        atexit.register(self.close)  # a failed run never reaches run_finished
        write_json_atomic(
            RunPaths(run_dir).file(WANDB_RECORD),
            {"id": run_id, "project": project, "entity": entity},
        )
        # Every value is plotted against the env step, so a resumed session's rows join the curves.
        self.run.define_metric(STEP_METRIC)
        self.run.define_metric("*", step_metric=STEP_METRIC)

    def episode_finished(self, row: dict[str, Any]) -> None:
        self._log(episode_scalars(row), row["step"])

    def evaluated(self, row: dict[str, Any]) -> None:
        self._log(eval_scalars(row), row["step"])

    def scalars(self, step: int, values: dict[str, float]) -> None:
        self._log(training_scalars(values), step)

    def video_saved(self, step: int, path: Path) -> None:
        if self.run is not None:
            import wandb

            self._guarded(
                "video",
                lambda: self.run.log(
                    {"eval/video": wandb.Video(str(path), format="mp4"), STEP_METRIC: int(step)}
                ),
            )

    def run_finished(self, summary: dict[str, Any]) -> None:
        if self.run is not None:
            final = {"last100": summary.get("last100"), "best_eval": summary.get("best_eval")}
            self._guarded(
                "summary",
                lambda: self.run.summary.update(
                    {key: value for key, value in final.items() if value is not None}
                ),
            )
        self.close()

    def close(self) -> None:
        run, self.run = self.run, None
        if run is None:
            return
        try:
            import wandb

            run.finish()
            wandb.teardown()  # stops wandb's service; the next run of this process starts afresh
        except Exception as exc:  # noqa: BLE001 - the run itself is saved already
            self.warn(f"warning: W&B could not finish its run ({describe(exc)})")
