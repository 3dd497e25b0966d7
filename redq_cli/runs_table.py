"""Reading run folders into records, and `redq ls`: one table of every run under a folder.

Plots and the sweep overview read runs through `load_runs` too, so a cut-off
CSV line (a run killed mid-write) is handled in one place: the row is
skipped and a warning names the file.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

import numpy as np

from .store import RunError, is_run_dir, read_csv_rows

Warn = Callable[[str], None]


def warn_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- finding run folders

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


# ---------------------------------------------------------------------------- one run

@dataclass
class RunRecord:
    path: Path
    name: str
    config: dict[str, Any]
    status: dict[str, Any]
    episodes: dict[str, np.ndarray] = field(default_factory=dict)  # step, return, time_s
    evals: dict[str, np.ndarray] = field(default_factory=dict)  # step, mean_return, time_s

    @property
    def env_id(self) -> str:
        return str(self.config.get("env_id", "?"))

    @property
    def experiment_id(self) -> str:
        return str(self.config.get("experiment_id", "?"))

    @property
    def seed(self) -> Optional[int]:
        return self.config.get("seed")

    @property
    def algo(self) -> str:
        return str(self.config.get("algo", ""))

    @property
    def alpha(self) -> Optional[float]:
        return self.config.get("alpha")

    @property
    def steps_total(self) -> Optional[int]:
        return self.status.get("steps", self.config.get("steps"))

    @property
    def step_done(self) -> int:
        """status.json is written at session ends; the CSVs show how far a live run has got."""
        candidates = [int(self.status.get("step") or 0)]
        for table in (self.episodes, self.evals):
            if len(table.get("step", ())):
                candidates.append(int(table["step"][-1]))
        return max(candidates)

    @property
    def last100(self) -> Optional[float]:
        returns = self.episodes.get("return")
        if returns is None or len(returns) == 0:
            return self.status.get("last100")
        return float(np.mean(returns[-100:]))

    @property
    def best_eval(self) -> Optional[float]:
        means = self.evals.get("mean_return")
        if means is None or len(means) == 0:
            return self.status.get("best_eval")
        return float(np.max(means))

    @property
    def train_hours(self) -> Optional[float]:
        """Training time (excluding time the run was stopped): status.json, else the last CSV time_s."""
        seconds = self.status.get("train_time_s")
        if seconds is None:
            times = [t["time_s"][-1] for t in (self.episodes, self.evals) if len(t.get("time_s", ()))]
            seconds = max(times) if times else None
        return None if seconds is None else float(seconds) / 3600.0

    @property
    def state(self) -> str:
        state = self.status.get("state")
        if state is None:
            return "interrupted" if self.step_done else "new"
        if state == "running" and not _lock_is_live(self.path):
            return "interrupted"  # the training process died without recording its end (kill -9, power cut)
        return str(state)

    @property
    def wall_hours(self) -> Optional[float]:
        """Wall-clock time of all training sessions (a live one counts up to now)."""
        sessions = self.status.get("sessions") or []
        total, now = 0.0, dt.datetime.now(dt.timezone.utc)
        for s in sessions:
            try:
                start = dt.datetime.fromisoformat(s["started_at"])
                end = dt.datetime.fromisoformat(s["ended_at"]) if s.get("ended_at") else now
            except (KeyError, TypeError, ValueError):
                continue
            total += max((end - start).total_seconds(), 0.0)
        if self.status.get("state") == "running" and self.status.get("updated_at") and _lock_is_live(self.path):
            try:
                total += max((now - dt.datetime.fromisoformat(self.status["updated_at"])).total_seconds(), 0.0)
            except ValueError:
                pass
        return total / 3600.0 if sessions or total else None


def _lock_is_live(run_dir: Path) -> bool:
    lock = Path(run_dir) / ".lock"
    try:
        host, _, pid = lock.read_text().strip().partition(" ")
    except OSError:
        return False
    if host != socket.gethostname() or not pid.isdigit():
        return True  # held on another machine: trust it
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _read_table(path: Path, columns: tuple[str, ...], warn: Warn) -> dict[str, np.ndarray]:
    rows = read_csv_rows(path)
    values: dict[str, list[float]] = {c: [] for c in columns}
    bad = 0
    for row in rows:
        try:
            parsed = [float(row[c]) for c in columns]
        except (KeyError, TypeError, ValueError):
            bad += 1
            continue
        for c, v in zip(columns, parsed):
            values[c].append(v)
    if path.exists():
        with open(path, newline="") as fh:
            lines = sum(1 for line in fh if line.strip())
        bad = max(bad, lines - 1 - len(values[columns[0]]))
    if bad:
        warn(f"warning: skipped {bad} incomplete row(s) in {path} (a run killed mid-write?)")
    out = {c: np.asarray(v, dtype=np.float64) for c, v in values.items()}
    order = np.argsort(out["step"], kind="stable")  # resumed runs append in order; be safe anyway
    return {c: v[order] for c, v in out.items()}


def load_run(path: Path, root: Optional[Path] = None, warn: Warn = warn_stderr) -> RunRecord:
    path = Path(path)
    try:
        config = json.loads((path / "config.json").read_text())
    except (OSError, ValueError) as exc:
        raise RunError(f"{path / 'config.json'} is unreadable ({exc})") from None
    status: dict[str, Any] = {}
    if (path / "status.json").exists():
        try:
            status = json.loads((path / "status.json").read_text())
        except (OSError, ValueError):
            warn(f"warning: {path / 'status.json'} is unreadable; ignoring it")
    if root is not None and path != Path(root):
        name = str(path.relative_to(root))
    else:
        name = path.name
    return RunRecord(
        path=path, name=name, config=config, status=status,
        episodes=_read_table(path / "episodes.csv", ("step", "return", "time_s"), warn),
        evals=_read_table(path / "evals.csv", ("step", "mean_return", "time_s"), warn))


def load_runs(paths: Iterable[Path], warn: Warn = warn_stderr) -> list[RunRecord]:
    """Every run under each path, each folder once, in a stable order."""
    seen: set[Path] = set()
    records = []
    for root in paths:
        root = Path(root)
        for run_dir in find_run_dirs(root):
            key = run_dir.resolve()
            if key in seen:
                continue
            seen.add(key)
            base = root if root != run_dir else None
            records.append(load_run(run_dir, base, warn))
    return records


# ---------------------------------------------------------------------------- redq ls

LS_COLUMNS = ("name", "env", "experiment_id", "seed", "step", "steps", "last100", "best_eval", "status",
              "wall_hours")


def ls_rows(records: list[RunRecord]) -> list[dict[str, Any]]:
    from .envs import short_name

    return [{
        "name": r.name, "path": str(r.path), "env": short_name(r.env_id), "env_id": r.env_id,
        "experiment_id": r.experiment_id, "seed": r.seed, "step": r.step_done, "steps": r.steps_total,
        "last100": _round(r.last100), "best_eval": _round(r.best_eval), "status": r.state,
        "wall_hours": _round(r.wall_hours, 4), "train_hours": _round(r.train_hours, 4),
        "error": r.status.get("error"),
    } for r in records]


def _round(value: Optional[float], digits: int = 2) -> Optional[float]:
    return None if value is None else round(float(value), digits)


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


STATUS_STYLE = {"finished": "green", "running": "cyan", "interrupted": "yellow", "failed": "red"}


def render_ls(rows: list[dict[str, Any]], console) -> None:
    from rich.table import Table

    table = Table(show_edge=False, pad_edge=False, header_style="bold")
    table.add_column("run", overflow="fold", min_width=16)
    for col in ("env", "experiment id"):
        table.add_column(col, no_wrap=True)
    for col in ("seed", "steps", "last100", "best eval"):
        table.add_column(col, justify="right", no_wrap=True)
    table.add_column("status", no_wrap=True)
    table.add_column("wall h", justify="right", no_wrap=True)
    for r in rows:
        style = STATUS_STYLE.get(r["status"], "")
        table.add_row(r["name"], r["env"], r["experiment_id"], _fmt(r["seed"]),
                      f"{r['step']}/{_fmt(r['steps'])}", _fmt(r["last100"]), _fmt(r["best_eval"]),
                      f"[{style}]{r['status']}[/]" if style else r["status"], _fmt(r["wall_hours"], 2))
    console.print(table)


def ls_command(runs_dir: Path, as_json: bool) -> int:
    records = load_runs([runs_dir])
    rows = ls_rows(records)
    if as_json:
        print(json.dumps(rows, indent=2))
        return 0
    if not rows:
        warn_stderr(f"no runs under {runs_dir}/ (train one with `redq train lunar`)")
        return 0
    from rich.console import Console

    # Piped output has no terminal width; a wide one keeps every cell whole.
    render_ls(rows, Console() if sys.stdout.isatty() else Console(width=220))
    return 0


# ---------------------------------------------------------------------------- the sweep overview

@dataclass
class OverviewRow:
    name: str
    steps: int
    status: str = "pending"
    step: int = 0
    last100: Optional[float] = None
    error: Optional[str] = None
    rate: Optional[float] = None
    _origin: Optional[tuple[float, int]] = None  # (time, step) when this session started

    def update(self, step: int, last100: Optional[float], at: float) -> None:
        if self._origin is None:
            self._origin = (at, step)
        elif at > self._origin[0] and step > self._origin[1]:
            self.rate = (step - self._origin[1]) / (at - self._origin[0])
        self.step = max(self.step, step)
        if last100 is not None:
            self.last100 = last100

    @property
    def eta_s(self) -> Optional[float]:
        return (self.steps - self.step) / self.rate if self.rate else None


def _clock(seconds: Optional[float]) -> str:
    if seconds is None:
        return "-"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


class SweepOverview:
    """Every run of a sweep: a rich Live table on a terminal, plain lines otherwise.

    The table fits 26 runs (Table 1 on both envs) on one screen; on a smaller
    terminal finished and pending runs fold into one summary line.
    """

    def __init__(self, title: str, rows: list[OverviewRow], stream=None, heartbeat_s: float = 60.0) -> None:
        self.title = title
        self.rows = {r.name: r for r in rows}
        self.stream = stream or sys.stdout
        self.heartbeat_s = heartbeat_s
        self._last_beat = 0.0
        self.live = None
        self.console = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "SweepOverview":
        if self.stream.isatty():
            from rich.console import Console
            from rich.live import Live

            self.console = Console(file=self.stream)
            self.live = Live(self.table(), console=self.console, refresh_per_second=2, transient=False)
            self.live.start()
        else:
            self._line(f"{self.title}: {len(self.rows)} runs")
        self._last_beat = time.monotonic()
        return self

    def __exit__(self, *exc) -> None:
        if self.live is not None:
            self.live.update(self.table(full=True))
            self.live.stop()

    # ------------------------------------------------------------------ events
    def event(self, kind: str, name: str, *args) -> None:
        row = self.rows[name]
        if kind == "launched":
            row.status = "starting"
        elif kind == "started":
            start_step, at = args
            row.status, row.step = "running", max(row.step, int(start_step))
            row.update(int(start_step), None, at)
            self._line(f"{name}: {'resumed at step ' + str(start_step) if start_step else 'started'}")
        elif kind == "progress":
            step, last100, at = args
            row.update(int(step), last100, at)
        elif kind == "done":
            result = args[0]
            row.status = result["status"]
            row.step = int(result.get("step") or row.step)
            row.last100 = result.get("last100", row.last100)
            row.error = result.get("error")
            detail = f"FAILED: {row.error}" if row.status == "failed" else (
                f"{row.status} at step {row.step}, last100 {_fmt(row.last100)}")
            self._line(f"[{self.finished_count}/{len(self.rows)}] {name}: {detail}")
        self.refresh()

    @property
    def finished_count(self) -> int:
        return sum(r.status in ("finished", "skipped", "failed", "interrupted") for r in self.rows.values())

    def refresh(self) -> None:
        if self.live is not None:
            self.live.update(self.table())
            return
        now = time.monotonic()
        if now - self._last_beat >= self.heartbeat_s:
            self._last_beat = now
            for r in self.rows.values():
                if r.status == "running":
                    rate = "-" if r.rate is None else f"{r.rate:.1f}"
                    self._line(f"  {r.name}: step {r.step}/{r.steps}, {rate} steps/s, last100 {_fmt(r.last100)}, "
                               f"eta {_clock(r.eta_s)}")

    def _line(self, text: str) -> None:
        if self.live is None:
            print(text, file=self.stream, flush=True)

    # ------------------------------------------------------------------ the table
    def summary(self) -> str:
        counts: dict[str, int] = {}
        for r in self.rows.values():
            counts[r.status] = counts.get(r.status, 0) + 1
        return ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))

    def table(self, full: bool = False):
        from rich.table import Table

        rows = list(self.rows.values())
        hidden: list[OverviewRow] = []
        height = self.console.height if self.console is not None else 100
        if not full and len(rows) + 6 > height:  # keep what changes on screen
            shown = [r for r in rows if r.status not in ("finished", "skipped", "pending")]
            hidden = [r for r in rows if r not in shown]
            rows = shown
        table = Table(title=f"{self.title}  ({self.summary()})", title_justify="left", show_edge=False,
                      pad_edge=False, header_style="bold", expand=False)
        table.add_column("run", no_wrap=True, overflow="ellipsis", max_width=48)
        table.add_column("status", no_wrap=True)
        for col in ("step", "steps/s", "last100", "eta"):
            table.add_column(col, justify="right", no_wrap=True)
        for r in rows:
            style = STATUS_STYLE.get(r.status, "")
            table.add_row(r.name, f"[{style}]{r.status}[/]" if style else r.status, f"{r.step}/{r.steps}",
                          "-" if r.rate is None else f"{r.rate:.1f}", _fmt(r.last100),
                          _clock(r.eta_s) if r.status == "running" else "-")
        notes = [f"{r.name}: {r.error}" for r in self.rows.values() if r.status == "failed"][:3]
        if hidden:
            notes.append(f"{len(hidden)} finished or pending runs not shown (terminal too small)")
        if notes:
            table.caption = "\n".join(notes)
            table.caption_justify = "left"
        return table
