"""One training session on a run folder: lock, status, signals, progress, then the trainer.

`start_run` creates a fresh run folder; `resume_run` continues one in place.
Both end in `run_session`, which owns everything a process needs around
`Trainer.run` and nothing of the algorithm.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import signal
import socket
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Optional

from .config import ALGORITHM_FIELDS, RESUME_SAFE_FIELDS, ConfigError, RunConfig
from .envs import short_name
from .events import MultiEvents, TrainEvents
from .progress import format_optional, make_progress
from .store import CheckpointStore, RunError, read_json, require_run_dir, unique_run_dir, write_json_atomic
from .trainer import StopFlag, Trainer, TrainResult, write_config


def now_iso() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def default_run_name(cfg: RunConfig) -> str:
    return f"{cfg.experiment_id}-{short_name(cfg.env_id)}-s{cfg.seed}"


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("redq-cli", "torch", "gymnasium", "numpy", "box2d"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    return out


# ---------------------------------------------------------------------------- lock

@contextmanager
def run_lock(run_dir: Path, warn=print):
    """One training process per run folder; a lock left by a dead process is taken over."""
    lock = Path(run_dir) / ".lock"
    me = f"{socket.gethostname()} {os.getpid()}"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            with os.fdopen(fd, "w") as fh:
                fh.write(me)
            break
        except FileExistsError:
            host, _, pid = lock.read_text().strip().partition(" ")
            if host == socket.gethostname() and pid.isdigit() and not _alive(int(pid)):
                warn(f"warning: taking over the stale lock of dead process {pid} on {run_dir}")
                lock.unlink(missing_ok=True)
                continue
            raise RunError(f"{run_dir} is being trained by process {pid} on {host} (lock {lock})")
    else:
        raise RunError(f"could not lock {run_dir}")
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ---------------------------------------------------------------------------- status.json

def update_status(run_dir: Path, **fields: Any) -> dict[str, Any]:
    path = Path(run_dir) / "status.json"
    status = read_json(path) if path.exists() else {"sessions": []}
    status.update(fields)
    write_json_atomic(path, status)
    return status


def _record_session(run_dir: Path, session: dict[str, Any], outcome: str, result: Optional[TrainResult],
                    error: str = "") -> None:
    path = Path(run_dir) / "status.json"
    status = read_json(path) if path.exists() else {"sessions": []}
    session = dict(session, ended_at=now_iso(), outcome=outcome)
    if result is not None:
        session["end_step"] = result.step
        status.update(step=result.step, train_time_s=round(result.train_time_s, 3),
                      last100=result.last100, best_eval=result.best_eval, agent=result.agent)
    status["sessions"] = [*status.get("sessions", []), session]
    status["stopped_time_s"] = round(_stopped_seconds(status["sessions"]), 3)
    status.update(state=outcome, error=error or None, updated_at=now_iso())
    write_json_atomic(path, status)


def _stopped_seconds(sessions: list[dict[str, Any]]) -> float:
    """Wall-clock time between one session's end and the next one's start."""
    total = 0.0
    for before, after in zip(sessions, sessions[1:]):
        gap = dt.datetime.fromisoformat(after["started_at"]) - dt.datetime.fromisoformat(before["ended_at"])
        total += max(gap.total_seconds(), 0.0)
    return total


# ---------------------------------------------------------------------------- signals

@contextmanager
def stop_on_signals(stop: StopFlag):
    """Ctrl-C, SIGTERM and SIGHUP (terminal closed) ask the loop to stop after the current step and save."""
    def handler(signum, _frame):
        if stop.requested:  # second Ctrl-C: give up immediately
            raise KeyboardInterrupt
        stop.request(signal.Signals(signum).name)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


# ---------------------------------------------------------------------------- entry points

def start_run(cfg: RunConfig, runs_dir: Path, name: Optional[str], quiet: bool = False,
              extra_events: Optional[TrainEvents] = None, out=print) -> TrainResult:
    run_dir = unique_run_dir(runs_dir, name or default_run_name(cfg))
    write_config(run_dir, cfg, {"command": sys.argv, "versions": package_versions(), "created_at": now_iso()})
    for sub in ("checkpoints", "videos", "frames"):
        (run_dir / sub).mkdir(exist_ok=True)
    out(f"run folder: {run_dir}")
    return run_session(cfg, run_dir, quiet=quiet, extra_events=extra_events, out=out)


def load_run_config(run_dir: Path) -> RunConfig:
    data = read_json(Path(run_dir) / "config.json")
    return RunConfig.from_json(data)


def resume_config(saved: RunConfig, overrides: dict[str, Any]) -> RunConfig:
    """Apply the safe overrides of `redq resume`; refuse anything that changes the algorithm."""
    refused = [k for k, v in overrides.items() if v is not None and k not in RESUME_SAFE_FIELDS]
    if refused:
        raise ConfigError(f"resume cannot change {', '.join(refused)}: it would change the algorithm "
                          f"(allowed: {', '.join(RESUME_SAFE_FIELDS)})")
    data = saved.to_json()
    data.update({k: v for k, v in overrides.items() if v is not None})
    cfg = RunConfig.from_json(data)
    from .config import validate

    validate(cfg)
    return cfg


def resume_run(run_dir: Path, overrides: dict[str, Any], quiet: bool = False,
               extra_events: Optional[TrainEvents] = None, out=print) -> TrainResult:
    run_dir = require_run_dir(run_dir)
    saved = load_run_config(run_dir)
    cfg = resume_config(saved, overrides)
    changed = {k: getattr(cfg, k) for k in RESUME_SAFE_FIELDS if getattr(cfg, k) != getattr(saved, k)}
    if changed:
        config = read_json(run_dir / "config.json")
        history = config.setdefault("resume_overrides", [])
        history.append({"at": now_iso(), "changed": changed})
        config.update(cfg.to_json())
        write_json_atomic(run_dir / "config.json", config)
    out(f"run folder: {run_dir}")
    return run_session(cfg, run_dir, quiet=quiet, extra_events=extra_events, resume=True, out=out)


def run_session(cfg: RunConfig, run_dir: Path, quiet: bool, extra_events: Optional[TrainEvents] = None,
                resume: bool = False, out=print) -> TrainResult:
    stop = StopFlag()
    progress = make_progress(cfg.steps, quiet=quiet)
    events = MultiEvents(progress, extra_events)
    with run_lock(run_dir, warn=out):
        trainer = Trainer(cfg, run_dir, events=events, stop=stop)
        start_step = 0
        if resume:
            loaded = CheckpointStore(run_dir, keep=cfg.keep).load_with_fallback(device=trainer.device, warn=out)
            _check_compatible(cfg, loaded.meta["config"], loaded.path)
            trainer.restore(loaded)
            start_step = trainer.step
            if trainer.step >= cfg.steps:
                out(f"{run_dir} already has {trainer.step} steps (>= --steps {cfg.steps}); "
                    "pass a larger --steps to extend it")
        session = {"started_at": now_iso(), "start_step": start_step, "pid": os.getpid()}
        update_status(run_dir, state="running", steps=cfg.steps, updated_at=now_iso())
        result: Optional[TrainResult] = None
        try:
            with stop_on_signals(stop), _live(progress):
                result = trainer.run()
        except BaseException as exc:
            _record_session(run_dir, session, "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed",
                            None, error=f"{type(exc).__name__}: {exc}")
            raise
        _record_session(run_dir, session, "interrupted" if result.interrupted else "finished", result)
    _print_summary(result, cfg, out)
    return result


@contextmanager
def _live(progress):
    if hasattr(progress, "__enter__"):
        with progress:
            yield
    else:
        yield


def _check_compatible(cfg: RunConfig, saved: dict[str, Any], path: Path) -> None:
    current = cfg.to_json()
    diffs = [k for k in ALGORITHM_FIELDS if k in saved and saved[k] != current.get(k)]
    if diffs:
        raise RunError(f"{path} was written with a different configuration ({', '.join(diffs)}); "
                       "it cannot be resumed with this config.json")


def _print_summary(result: TrainResult, cfg: RunConfig, out) -> None:
    verb = "stopped" if result.interrupted else "finished"
    out(f"{verb} at step {result.step}/{cfg.steps}: {result.episodes} episodes, last-100 return "
        f"{format_optional(result.last100)}, best eval {format_optional(result.best_eval)}, "
        f"{result.train_time_s / 3600:.2f} h training")
    renorm = result.agent.get("batch_renorm")
    if renorm:
        out("batch renorm phase: " + ", ".join(f"{net} {s['phase']} after {s['calls']} training calls "
                                               f"(warm-up {s['warmup']})" for net, s in renorm.items()))
    out(f"run folder: {result.run_dir}")
    if result.interrupted:
        out(f"resume with: redq resume {result.run_dir}")
