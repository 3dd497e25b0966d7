"""One training session on a run folder: lock, status, signals, progress, then the trainer.

`start_run` creates a fresh run folder; `resume_run` continues one in place.
Both apply the process-wide runtime settings first (`apply_runtime_settings`:
torch's CPU threads, malloc keeping freed memory) and end in `run_session`,
which owns everything a process needs around `Trainer.run` and nothing of
the algorithm.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import secrets
import subprocess
import sys
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Optional

import torch

from redq_cli.algo.config import RunConfig
from redq_cli.algo.field_roles import RESUME_SAFE_FIELDS, algorithm_differences, resume_config
from redq_cli.algo.kernels import IMPLEMENTATIONS
from redq_cli.errors import OutputWriteError, RunError
from redq_cli.formatting import format_optional, now_iso
from redq_cli.runs.config_format import migrate_config_json
from redq_cli.runs.durable import write_json_atomic
from redq_cli.runs.folders import (
    check_run_target,
    default_run_name,
    require_run_dir,
    unique_run_dir,
)
from redq_cli.runs.lock import run_lock
from redq_cli.runs.paths import POINTERS, RunPaths, checkpoint_step, is_checkpoint_name
from redq_cli.runs.published import has_published_policy
from redq_cli.runs.reading import read_json, read_run_config, run_config_record
from redq_cli.runs.records import RunStatus, session_spans
from redq_cli.train.events import MultiEvents, TrainEvents
from redq_cli.train.machine import apply_runtime_settings, session_machine
from redq_cli.train.progress import make_progress
from redq_cli.train.run_estimate import run_estimate_lines
from redq_cli.train.stopping import StopFlag, stop_on_signals
from redq_cli.train.thread_governor import ThreadGovernor, usable_cores
from redq_cli.train.trainer import Trainer, TrainResult


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("redq-cli", "torch", "gymnasium", "numpy", "box2d"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    commit = source_commit()
    if commit:
        out["redq-cli commit"] = commit
    return out


def source_commit() -> Optional[str]:
    """The git commit the running redq_cli comes from ('<sha>-dirty' with uncommitted changes), else
    None.

    Recorded with every run and session, so a study run from a pinned checkout says which code
    trained it.
    """
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no", "--", "."],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return sha.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


# ---------------------------------------------------------------------------- status.json


def read_status(run_dir: Path, warn=print) -> dict[str, Any]:
    """status.json as a dict; a damaged one (only the lock holder calls this) is set aside with a
    warning."""
    path = RunPaths(run_dir).status
    if not path.exists():
        return {"sessions": []}
    try:
        return RunStatus.parse(read_json(path), path).data
    except RunError as exc:
        aside = path.with_name(f"status.json.damaged-{secrets.token_hex(2)}")
        os.replace(path, aside)
        warn(f"warning: {exc}; moved it to {aside.name} and started a new one")
        return {"sessions": []}


def recorded_kernels(status: dict[str, Any]) -> Optional[str]:
    """The implementation status.json says the run's update last ran on (agent.kernels.ran), or None
    for a run folder from before that record or one whose record names no implementation of
    today's."""
    agent = status.get("agent")
    kernels = agent.get("kernels") if isinstance(agent, dict) else None
    ran = kernels.get("ran") if isinstance(kernels, dict) else None
    return ran if isinstance(ran, str) and ran in IMPLEMENTATIONS else None


def update_status(run_dir: Path, **fields: Any) -> dict[str, Any]:
    status = read_status(run_dir)
    status.update(fields)
    write_json_atomic(RunPaths(run_dir).status, status)
    return status


def _record_session(
    run_dir: Path,
    session: dict[str, Any],
    outcome: str,
    result: Optional[TrainResult],
    error: str = "",
) -> None:
    status = read_status(run_dir)
    session = dict(session, ended_at=now_iso(), outcome=outcome)
    if result is not None:
        session["end_step"] = result.step
        status.update(
            step=result.step,
            train_time_s=round(result.train_time_s, 3),
            last100=result.last100,
            best_eval=result.best_eval,
            agent=result.agent,
        )
    status["sessions"] = [*status.get("sessions", []), session]
    status["stopped_time_s"] = round(_stopped_seconds(status["sessions"]), 3)
    status.update(state=outcome, error=error or None, updated_at=now_iso())
    write_json_atomic(RunPaths(run_dir).status, status)


def _stopped_seconds(sessions: list[dict[str, Any]]) -> float:
    """Wall-clock time between one session's end and the next one's start."""
    spans = session_spans(sessions, dt.datetime.now(dt.timezone.utc))
    return sum(
        max((after[0] - before[1]).total_seconds(), 0.0)
        for before, after in zip(spans, spans[1:])
        if before and after
    )


# ---------------------------------------------------------------------------- entry points


def start_run(
    cfg: RunConfig,
    runs_dir: Path,
    name: Optional[str],
    quiet: bool = False,
    extra_events: Optional[TrainEvents] = None,
    out=print,
) -> TrainResult:
    """Build everything that can fail (name, --runs-dir, env, agent, buffer), then create the folder
    and train.

    The signals are taken over before the folder is created: a SIGTERM or Ctrl-C in the moment
    between the folder appearing and the first step asks the loop to stop, as it does at any later
    moment, so the run still ends with a checkpoint and `redq resume` continues it.
    """
    check_run_target(runs_dir, name)
    name = name if name is not None else default_run_name(cfg)
    if not quiet:  # before the trainer is built: building it seeds every stream the probe drew from
        for line in run_estimate_lines(cfg, 0, warn=out):
            out(line)
    apply_runtime_settings(cfg.threads)
    trainer = Trainer(cfg)
    stop = StopFlag()
    with stop_on_signals(stop):
        run_dir = unique_run_dir(runs_dir, name)
        write_json_atomic(
            RunPaths(run_dir).config,
            {
                **cfg.to_json(),
                "command": sys.argv,
                "versions": package_versions(),
                "created_at": now_iso(),
            },
        )
        for sub in ("checkpoints", "videos", "frames"):
            (run_dir / sub).mkdir(exist_ok=True)
        out(f"run folder: {run_dir}")
        with run_lock(run_dir, warn=out):
            trainer.attach(run_dir)
            return run_session(
                cfg, trainer, quiet=quiet, extra_events=extra_events, out=out, stop=stop
            )


def resume_run(
    run_dir: Path,
    overrides: dict[str, Any],
    quiet: bool = False,
    extra_events: Optional[TrainEvents] = None,
    out=print,
) -> TrainResult:
    """Continue a run in place: validate, take the lock, build and restore everything, and only then
    record the overrides in config.json (check, then change: a resume refused for its options, such
    as a device that is not there, leaves config.json as it was)."""
    run_dir = require_run_dir(run_dir)
    saved = read_run_config(run_dir)
    cfg = resume_config(saved, overrides)
    changed = {
        k: getattr(cfg, k) for k in RESUME_SAFE_FIELDS if getattr(cfg, k) != getattr(saved, k)
    }
    with run_lock(run_dir, warn=out):
        paths = RunPaths(run_dir)
        paths.buffer  # refuse a linked checkpoints/ or buffer folder before anything is written
        out(f"run folder: {run_dir}")
        if not quiet:  # the restore below sets every random stream the probe drew from
            done = read_status(run_dir, warn=out).get("step")
            for line in run_estimate_lines(cfg, done if isinstance(done, int) else 0, warn=out):
                out(line)
        apply_runtime_settings(cfg.threads)
        # A plain resume runs on the implementation the run ran on; an explicit --kernels chooses
        # again.
        recorded = (
            recorded_kernels(read_status(run_dir, warn=out))
            if overrides.get("kernels") is None
            else None
        )
        trainer = Trainer(cfg, run_dir, recorded_kernels=recorded)

        def restore(loaded) -> None:
            _check_compatible(cfg, loaded.record().config, loaded.path)
            trainer.restore(loaded, warn=out)

        if never_trained(
            run_dir
        ):  # stopped before its first save: its config is all there is to go on
            out(
                f"{run_dir} has no checkpoint yet (it stopped before its first save); "
                "training it from step 0 with its recorded configuration"
            )
            trainer.episodes_csv.truncate_after(0)
            trainer.evals_csv.truncate_after(0)
        else:
            trainer.store.load_with_fallback(device=trainer.device, warn=out, apply=restore)
        if changed:
            config = migrate_config_json(
                run_config_record(run_dir)[0]
            )  # rewritten in today's field names
            history = config.setdefault("resume_overrides", [])
            history.append({"at": now_iso(), "changed": changed})
            config.update(cfg.to_json())
            write_json_atomic(paths.config, config)
        if trainer.step >= cfg.steps:
            out(
                f"{run_dir} already has {trainer.step} steps (>= --steps {cfg.steps}); "
                "pass a larger --steps to extend it"
            )
        return run_session(cfg, trainer, quiet=quiet, extra_events=extra_events, out=out)


def never_trained(run_dir: Path) -> bool:
    """A run folder that holds no trained state at all, so resuming it is starting it: no checkpoint
    (not even a damaged or set-aside one), no step recorded in status.json and no published policy.
    A record of a finished run (`redq records`: its CSVs, status and final policy, no checkpoint) is
    not one."""
    paths = RunPaths(run_dir)
    saved = any(
        is_checkpoint_name(p.name) or p.name in POINTERS or p.name.startswith("corrupt-")
        for p in paths.entries(paths.checkpoints)
    )  # a damaged or set-aside checkpoint counts too
    return not saved and not read_status(run_dir).get("step") and not has_published_policy(run_dir)


def run_session(
    cfg: RunConfig,
    trainer: Trainer,
    quiet: bool,
    extra_events: Optional[TrainEvents] = None,
    out=print,
    stop: Optional[StopFlag] = None,
) -> TrainResult:
    """Train `trainer` (attached to its run folder, whose lock the caller holds) and record the
    session.

    `stop`: the flag of signals the caller took over already (a request made before the loop is
    kept)."""
    run_dir = trainer.run_dir
    progress = make_progress(cfg.steps, quiet=quiet)
    stop = stop if stop is not None else StopFlag()
    governor = thread_governor(cfg, trainer)
    session = {
        "started_at": now_iso(),
        "start_step": trainer.step,
        "pid": os.getpid(),
        "machine": session_machine(),
        "commit": source_commit(),
    }
    update_status(run_dir, state="running", steps=cfg.steps, updated_at=now_iso())
    result: Optional[TrainResult] = None
    try:
        with stop_on_signals(stop), _live(progress):
            result = trainer.run(
                MultiEvents(progress, governor, extra_events), stop, progress.refresh_s
            )
    except BaseException as exc:
        if governor is not None:
            session["threads_auto"] = governor.summary()
        _record_session(
            run_dir,
            session,
            "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed",
            None,
            error=f"{type(exc).__name__}: {exc}",
        )
        if isinstance(
            exc, KeyboardInterrupt
        ):  # given up before a checkpoint of this step was saved
            complete = trainer.store.checkpoints()
            last = f"step {checkpoint_step(complete[-1].name)}" if complete else "none"
            raise OutputWriteError(
                f"interrupted again: no checkpoint saved; the last complete one is {last} "
                f"(resume with: redq resume {run_dir})"
            ) from None
        raise
    if governor is not None:
        session["threads_auto"] = governor.summary()
    _record_session(run_dir, session, "interrupted" if result.interrupted else "finished", result)
    _print_summary(result, cfg, out)
    return result


def thread_governor(cfg: RunConfig, trainer: Trainer) -> Optional[ThreadGovernor]:
    """`--threads 0` on a CPU with more than one usable core: the governor that picks the count."""
    cores = usable_cores()
    if cfg.threads != 0 or trainer.device.type != "cpu" or cores < 2:
        return None
    return ThreadGovernor(cores, max(cfg.start_steps, trainer.step), torch.set_num_threads)


@contextmanager
def _live(progress):
    if hasattr(progress, "__enter__"):
        with progress:
            yield
    else:
        yield


def _check_compatible(cfg: RunConfig, saved: dict[str, Any], path: Path) -> None:
    diffs = algorithm_differences(saved, cfg)
    if diffs:
        raise RunError(
            f"{path} was written with a different configuration ({', '.join(diffs)}); "
            "it cannot be resumed with this config.json"
        )


def _print_summary(result: TrainResult, cfg: RunConfig, out) -> None:
    verb = "stopped" if result.interrupted else "finished"
    out(
        f"{verb} at step {result.step}/{cfg.steps}: {result.episodes} episodes, last-100 return "
        f"{format_optional(result.last100)}, best eval {format_optional(result.best_eval)}, "
        f"{result.train_time_s / 3600:.2f} h training"
    )
    renorm = result.agent.get("batch_renorm")
    if renorm:
        out(
            "batch renorm phase: "
            + ", ".join(
                f"{net} {s['phase']} after {s['calls']} training calls (warm-up {s['warmup']})"
                for net, s in renorm.items()
            )
        )
    out(f"run folder: {result.run_dir}")
    if result.interrupted:
        out(f"resume with: redq resume {result.run_dir}")
