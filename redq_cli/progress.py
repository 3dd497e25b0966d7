"""Live training display: a rich progress bar on a terminal, plain lines otherwise.

Only one rich Live display exists at a time: `RichProgress` owns it for the
duration of `with`, and messages go through its console so they print above
the bar instead of fighting it.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from pathlib import Path
from typing import Any, Optional

from .events import TrainEvents


def format_optional(value: Optional[float], digits: int = 1) -> str:
    """A number to `digits` decimals, or '-' when there is none yet."""
    return "-" if value is None else f"{value:.{digits}f}"


class StatusLine:
    """The numbers every display shows, updated from events."""

    def __init__(self) -> None:
        self.last_return: Optional[float] = None
        self.recent: list[float] = []
        self.last_eval: Optional[float] = None
        self.scalars: dict[str, float] = {}

    def episode(self, row: dict[str, Any]) -> None:
        self.last_return = float(row["return"])
        self.recent = (self.recent + [self.last_return])[-100:]

    @property
    def mean100(self) -> Optional[float]:
        return sum(self.recent) / len(self.recent) if self.recent else None

    def text(self) -> str:
        s = self.scalars
        f = format_optional
        return (f"ret {f(self.last_return)} | last100 {f(self.mean100)} | eval {f(self.last_eval)} | "
                f"alpha {f(s.get('alpha'), 3)} | q_loss {f(s.get('critic_loss'), 2)} | Q {f(s.get('mean_q'), 1)}")


class PlainProgress(TrainEvents):
    """No control characters: a line every `every_s` seconds and on each evaluation."""

    def __init__(self, total: int, stream=None, every_s: float = 10.0, quiet: bool = False) -> None:
        self.total, self.stream, self.every_s, self.quiet = total, stream or sys.stdout, every_s, quiet
        self.status = StatusLine()
        self._last_print = 0.0
        self._start_step = 0
        self._start_time = time.monotonic()
        self._samples: deque[tuple[float, int]] = deque()

    def _print(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def run_started(self, run_dir: Path, cfg, start_step: int) -> None:
        self._start_step, self._start_time = start_step, time.monotonic()
        self._last_print = self._start_time
        if not self.quiet:
            self._print(f"training {cfg.experiment_id} on {cfg.env_id} (seed {cfg.seed}) "
                        f"from step {start_step} to {cfg.steps}")

    def _rate(self, step: int) -> float:
        """Steps/s over the last ~30 s, so the warm-up's fast random steps do not distort the ETA."""
        now = time.monotonic()
        self._samples.append((now, step))
        while len(self._samples) > 2 and now - self._samples[0][0] > 30.0:
            self._samples.popleft()
        t0, s0 = self._samples[0]
        if now - t0 < 1e-3:
            t0, s0 = self._start_time, self._start_step
        return (step - s0) / max(now - t0, 1e-9)

    def progress(self, step: int) -> None:
        now = time.monotonic()
        if self.quiet or now - self._last_print < self.every_s:
            return
        self._last_print = now
        rate = self._rate(step)
        eta = (self.total - step) / rate if rate > 0 else float("inf")
        self._print(f"step {step}/{self.total} ({100 * step / self.total:.1f}%) | {rate:.1f} steps/s | "
                    f"eta {_duration(eta)} | {self.status.text()}")

    def episode_finished(self, row: dict[str, Any]) -> None:
        self.status.episode(row)

    def evaluated(self, row: dict[str, Any]) -> None:
        self.status.last_eval = float(row["mean_return"])
        if not self.quiet:
            self._print(f"eval at step {row['step']}: {row['mean_return']:.1f} ± {row['std_return']:.1f} "
                        f"over {row['episodes']} episodes")

    def scalars(self, step: int, values: dict[str, float]) -> None:
        self.status.scalars = values

    def message(self, text: str) -> None:
        self._print(text)


class RichProgress(PlainProgress):
    """A rich bar (steps done/total, steps/s, elapsed, ETA) with the status numbers on the line below."""

    def __init__(self, total: int, console=None) -> None:
        from rich.console import Console, Group
        from rich.live import Live
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)
        from rich.text import Text

        super().__init__(total)
        self.console = console or Console()
        self.bar = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]} steps/s"), TimeElapsedColumn(), TextColumn("eta"),
            TimeRemainingColumn(), console=self.console)
        self.task = self.bar.add_task("train", total=total, rate="-")
        self.status_text = Text("")
        self.live = Live(Group(self.bar, self.status_text), console=self.console, refresh_per_second=4)
        self._last_update = 0.0

    def __enter__(self) -> "RichProgress":
        self.live.start()
        return self

    def __exit__(self, *exc) -> None:
        self.live.stop()

    def _print(self, text: str) -> None:
        self.console.print(text, markup=False, highlight=False)

    def run_started(self, run_dir: Path, cfg, start_step: int) -> None:
        super().run_started(run_dir, cfg, start_step)
        self.bar.update(self.task, completed=start_step, description=cfg.experiment_id)

    def _refresh(self, step: int) -> None:
        self.bar.update(self.task, completed=step, rate=f"{self._rate(step):.1f}")
        self.status_text.plain = "  " + self.status.text()

    def progress(self, step: int) -> None:
        now = time.monotonic()
        if now - self._last_update < 0.2:  # the display redraws 4x/s; updating more often only costs time
            return
        self._last_update = now
        self._refresh(step)

    def evaluated(self, row: dict[str, Any]) -> None:
        self.status.last_eval = float(row["mean_return"])
        self._print(f"eval at step {row['step']}: {row['mean_return']:.1f} ± {row['std_return']:.1f}")

    def run_finished(self, summary: dict[str, Any]) -> None:
        self._refresh(summary["step"])


def _duration(seconds: float) -> str:
    if seconds == float("inf"):
        return "?"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def make_progress(total: int, quiet: bool, stream=None):
    """rich on an interactive terminal, plain lines otherwise, almost nothing with --quiet."""
    stream = stream or sys.stdout
    if quiet:
        return PlainProgress(total, stream=stream, quiet=True)
    if stream.isatty():
        return RichProgress(total)
    return PlainProgress(total, stream=stream)
