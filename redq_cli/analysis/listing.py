"""Reading run folders into records, and `redq ls`: one table of every run under a folder.

Plots and the sweep overview read runs through `load_runs` too, so a cut-off
CSV line (a run killed mid-write) is handled in one place: the row is
skipped and a warning names the file.
"""

from __future__ import annotations

import datetime as dt
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Optional

import numpy as np

from redq_cli.algo.envs import short_name
from redq_cli.errors import RunError, Warn, bad_runs_exit, warn_stderr
from redq_cli.formatting import format_optional, parse_iso
from redq_cli.returns import recent_mean
from redq_cli.runs.csv_logs import read_csv_rows
from redq_cli.runs.durable import json_text
from redq_cli.runs.folders import find_run_dirs
from redq_cli.runs.lock import lock_holder
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.reading import run_config_record
from redq_cli.runs.records import RunStatus, backwards_sessions, session_spans

# ---------------------------------------------------------------------------- one run


@dataclass
class RunRecord:
    path: Path
    name: str
    config: dict[str, Any]
    status: dict[str, Any]
    episodes: dict[str, np.ndarray] = field(default_factory=dict)  # step, return, time_s
    evals: dict[str, np.ndarray] = field(default_factory=dict)  # step, mean_return, time_s
    damage: Optional[str] = (
        None  # why the run's records cannot be trusted (listed by `redq ls`, skipped elsewhere)
    )
    # Set by analysis/rate_clock.py (`redq plot --rates`): the run's hours on a rate file's clock,
    # which the figures then use (its CSVs' time_s are on that clock too); train_hours always stays
    # what it measured.
    predicted_hours: Optional[float] = None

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
        return recent_mean(returns)

    @property
    def best_eval(self) -> Optional[float]:
        means = self.evals.get("mean_return")
        if means is None or len(means) == 0:
            return self.status.get("best_eval")
        return float(np.max(means))

    @property
    def train_hours(self) -> Optional[float]:
        """Training time (excluding time the run was stopped): status.json, else the last CSV
        time_s."""
        seconds = self.status.get("train_time_s")
        if seconds is None:
            times = [
                t["time_s"][-1] for t in (self.episodes, self.evals) if len(t.get("time_s", ()))
            ]
            seconds = max(times) if times else None
        return None if seconds is None else float(seconds) / 3600.0

    @property
    def figure_hours(self) -> Optional[float]:
        """The hours the wall-clock figures use: the rate clock's when there is one, else the
        measured ones."""
        return self.predicted_hours if self.predicted_hours is not None else self.train_hours

    @property
    def state(self) -> str:
        if self.damage:
            return "damaged"
        state = self.status.get("state")
        if state is None:
            return "interrupted" if self.step_done else "new"
        if state == "running" and lock_holder(self.path) is None:
            # the training process died without recording its end (kill -9, power cut)
            return "interrupted"
        return str(state)

    @property
    def wall_hours(self) -> Optional[float]:
        """Wall-clock time of all training sessions (a live one counts up to now)."""
        sessions = self.status.get("sessions") or []
        now = dt.datetime.now(dt.timezone.utc)
        spans = filter(None, session_spans(sessions, now))
        total = sum(max((end - start).total_seconds(), 0.0) for start, end in spans)
        if (
            self.status.get("state") == "running"
            and self.status.get("updated_at")
            and lock_holder(self.path) is not None
        ):
            try:
                total += max((now - parse_iso(self.status["updated_at"])).total_seconds(), 0.0)
            except ValueError:
                pass
        return total / 3600.0 if sessions or total else None


def _read_table(path: Path, columns: tuple[str, ...], warn: Warn) -> dict[str, np.ndarray]:
    rows = read_csv_rows(path, warn)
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
    if path.exists():  # counted as bytes: a line that is not UTF-8 was named by read_csv_rows
        lines = sum(1 for line in path.read_bytes().split(b"\n") if line.strip())
        bad = max(bad, lines - 1 - len(values[columns[0]]))
    if bad:
        warn(f"warning: skipped {bad} incomplete row(s) in {path} (a run killed mid-write?)")
    out = {c: np.asarray(v, dtype=np.float64) for c, v in values.items()}
    order = np.argsort(out["step"], kind="stable")  # resumed runs append in order; be safe anyway
    return {c: v[order] for c, v in out.items()}


def load_run(path: Path, root: Optional[Path] = None, warn: Warn = warn_stderr) -> RunRecord:
    """One run folder as a record; a damaged config.json gives a record with `damage` set, not an
    error."""
    path = Path(path)
    name = str(path.relative_to(root)) if root is not None and path != Path(root) else path.name
    paths = RunPaths(path)
    try:
        config, _ = run_config_record(path)
    except RunError as exc:
        return RunRecord(path=path, name=name, config={}, status={}, damage=str(exc))
    status = RunStatus.read_or_empty(paths.status, warn, "ignoring it")
    backwards = backwards_sessions(status.get("sessions") or [], dt.datetime.now(dt.timezone.utc))
    if backwards:
        numbers = ", ".join(map(str, backwards))
        warn(
            f"warning: {paths.status}: session(s) {numbers} end before they start "
            "(the clock was set back?); their wall-clock hours are not counted"
        )
    try:
        episodes = _read_table(paths.episodes_csv, ("step", "return", "time_s"), warn)
        evals = _read_table(paths.evals_csv, ("step", "mean_return", "time_s"), warn)
    except (RunError, OSError, UnicodeDecodeError) as exc:
        return RunRecord(
            path=path,
            name=name,
            config=config,
            status=status,
            damage=f"{path}: a training log cannot be read ({exc})",
        )
    return RunRecord(
        path=path, name=name, config=config, status=status, episodes=episodes, evals=evals
    )


def load_runs(
    paths: Iterable[Path], warn: Warn = warn_stderr, keep_damaged: bool = False
) -> list[RunRecord]:
    """Every run under each path, each folder once, in a stable order.

    A damaged run is named in a warning with the reason and left out, or kept
    (with `damage` set) for `redq ls` to list; it never stops the others.
    """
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
            record = load_run(run_dir, base, warn)
            if record.damage and not keep_damaged:
                warn(f"warning: skipping damaged run {run_dir}: {record.damage}")
                continue
            records.append(record)
    return records


def without_damaged(
    records: list[RunRecord], warn: Warn = warn_stderr
) -> tuple[list[RunRecord], list[str]]:
    """The healthy records, and the paths of the damaged ones, each named in one warning line."""
    damaged = [r for r in records if r.damage]
    for r in damaged:
        warn(f"warning: skipping damaged run {r.path}: {r.damage}")
    return [r for r in records if not r.damage], [str(r.path) for r in damaged]


# ---------------------------------------------------------------------------- redq ls


def ls_rows(records: list[RunRecord]) -> list[dict[str, Any]]:
    return [
        {
            "name": r.name,
            "path": str(r.path),
            "env": short_name(r.env_id),
            "env_id": r.env_id,
            "experiment_id": r.experiment_id,
            "seed": r.seed,
            "step": r.step_done,
            "steps": r.steps_total,
            "last100": _round(r.last100),
            "best_eval": _round(r.best_eval),
            "status": r.state,
            "wall_hours": _round(r.wall_hours, 4),
            "train_hours": _round(r.train_hours, 4),
            "error": r.damage or r.status.get("error"),
        }
        for r in records
    ]


def _round(value: Optional[float], digits: int = 2) -> Optional[float]:
    return None if value is None else round(float(value), digits)


STATUS_STYLE = {
    "finished": "green",
    "running": "cyan",
    "interrupted": "yellow",
    "failed": "red",
    "damaged": "red",
}


def render_ls(rows: list[dict[str, Any]], console) -> None:
    from rich.table import (
        Table,  # rich: for the table only, not for `import redq_cli.api` or `redq --help`
    )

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
        table.add_row(
            r["name"],
            r["env"],
            r["experiment_id"],
            format_optional(r["seed"]),
            f"{r['step']}/{format_optional(r['steps'])}",
            format_optional(r["last100"]),
            format_optional(r["best_eval"]),
            f"[{style}]{r['status']}[/]" if style else r["status"],
            format_optional(r["wall_hours"], 2),
        )
    console.print(table)


def ls_command(runs_dir: Path, as_json: bool) -> int:
    """List every run; a damaged one is listed as damaged and named on stderr, and the exit code is
    then 1 (bad_runs_exit), after the whole list."""
    records = load_runs([runs_dir], keep_damaged=True)
    rows = ls_rows(records)
    damaged = [r for r in records if r.damage]
    for r in damaged:
        warn_stderr(f"warning: damaged run {r.path}: {r.damage}")
    if as_json:
        print(json_text(rows, "the --json document"))
    elif not rows:
        warn_stderr(f"no runs under {runs_dir}/ (train one with `redq train lunar`)")
    else:
        from rich.console import Console  # see render_ls

        # Piped output has no terminal width; a wide one keeps every cell whole.
        render_ls(rows, Console() if sys.stdout.isatty() else Console(width=220))
    return bad_runs_exit([str(r.path) for r in damaged], len(records), "damaged")
