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
from typing import Any, Callable, Optional

from rich.console import Console, Group
from rich.live import Live
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn
from rich.table import Column
from rich.text import Text

from redq_cli.formatting import format_optional, hms, pack_fields, shorten_middle
from redq_cli.returns import RETURN_WINDOW, recent_mean
from redq_cli.train.events import TrainEvents


class RateMeter:
    """Steps/s of the update phase over a sliding time window, from (time, step) samples.

    Samples before `start_step` (the random warm-up, far faster than updating) are ignored, so
    after the first update no warm-up step feeds the rate. There is no rate until the kept samples
    span `min_span_s`; then it is measured over the last `window_s` seconds or more (the oldest
    sample is dropped only while the next one is still at least `window_s` old), evaluation and
    checkpoint pauses included, since the remaining steps will pay for them too. Samples closer than
    `resolution_s` to the previous one are skipped, which keeps the window small when called every
    step.
    """

    def __init__(
        self,
        start_step: int = 0,
        window_s: float = 120.0,
        min_span_s: float = 10.0,
        resolution_s: float = 0.5,
    ) -> None:
        self.start_step, self.window_s, self.min_span_s, self.resolution_s = (
            start_step,
            window_s,
            min_span_s,
            resolution_s,
        )
        self.samples: deque[tuple[float, int]] = deque()

    def add(self, now: float, step: int) -> None:
        if step < self.start_step or (
            self.samples and now - self.samples[-1][0] < self.resolution_s
        ):
            return
        self.samples.append((now, step))
        while len(self.samples) > 2 and now - self.samples[1][0] >= self.window_s:
            self.samples.popleft()

    def rate(self) -> Optional[float]:
        """Steps per second, or None while measuring (or still in the warm-up)."""
        if len(self.samples) < 2:
            return None
        (t0, s0), (t1, s1) = self.samples[0], self.samples[-1]
        return (s1 - s0) / (t1 - t0) if t1 - t0 >= self.min_span_s else None

    def eta(self, step: int, total: int) -> Optional[float]:
        """Seconds to `total` at the current rate; None without a rate (or with a zero one)."""
        rate = self.rate()
        return (total - step) / rate if rate else None

    def rate_text(self, step: int) -> str:
        if step < self.start_step:
            return "warm-up"
        rate = self.rate()
        return "measuring" if rate is None else f"{rate:.1f} steps/s"


class StatusLine:
    """The numbers every display shows, updated from events."""

    def __init__(self) -> None:
        self.last_return: Optional[float] = None
        self.recent: deque[float] = deque(maxlen=RETURN_WINDOW)
        self.last_eval: Optional[float] = None
        self.best_eval: Optional[float] = None
        self.scalars: dict[str, float] = {}

    def episode(self, row: dict[str, Any]) -> None:
        self.last_return = float(row["return"])
        self.recent.append(self.last_return)

    def evaluation(self, mean_return: float) -> None:
        self.last_eval = mean_return
        self.best_eval = mean_return if self.best_eval is None else max(self.best_eval, mean_return)

    def restore(self, state: dict[str, Any]) -> None:
        """Numbers a resumed run had at its checkpoint (`Trainer.restored_numbers`)."""
        self.recent = deque((float(r) for r in state["recent_returns"]), maxlen=RETURN_WINDOW)
        self.last_return = self.recent[-1] if self.recent else None
        self.last_eval, self.best_eval = state["last_eval"], state["best_eval"]
        self.scalars = dict(state["scalars"])

    @property
    def mean100(self) -> Optional[float]:
        return recent_mean(self.recent)

    def fields(self) -> list[str]:
        s = self.scalars
        f = format_optional
        return [
            f"ret {f(self.last_return)}",
            f"last100 {f(self.mean100)}",
            f"eval {f(self.last_eval)} (best {f(self.best_eval)})",
            f"alpha {f(s.get('alpha'), 3)}",
            f"q_loss {f(s.get('critic_loss'), 2)}",
            f"Q {f(s.get('mean_q'), 1)}",
        ]

    def text(self) -> str:
        return " | ".join(self.fields())


def header_fields(cfg, start_step: int) -> list[str]:
    """The line a run starts with, in parts a narrow terminal may put on lines of their own."""
    return [
        f"training {cfg.experiment_id}",
        f"on {cfg.env_id} (seed {cfg.seed})",
        f"from step {start_step} to {cfg.steps}",
    ]


class PlainProgress(TrainEvents):
    """No control characters: a line every `every_s` seconds and on each evaluation."""

    def __init__(
        self,
        total: int,
        stream=None,
        every_s: float = 10.0,
        quiet: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total, self.stream, self.every_s, self.quiet = (
            total,
            stream or sys.stdout,
            every_s,
            quiet,
        )
        self.clock = clock
        # How often the trainer sends fresh training scalars (`live_scalars`); None: never
        # (--quiet).
        self.refresh_s: Optional[float] = None if quiet else 1.0
        self.status = StatusLine()
        self.meter = RateMeter()
        self._last_print = clock()

    def _print(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def run_started(self, run_dir: Path, cfg, start_step: int) -> None:
        self.meter = RateMeter(start_step=max(start_step, cfg.start_steps))
        self._last_print = self.clock()
        if not self.quiet:
            self._print_header(header_fields(cfg, start_step))

    def _print_header(self, fields: list[str]) -> None:
        self._print(" ".join(fields))

    def restored(self, state: dict[str, Any]) -> None:
        self.status.restore(state)
        if not self.quiet:
            self._print(
                f"resumed at step {state['step']} ({state['episode']} episodes) | "
                f"{self.status.text()}"
            )

    def line(self, step: int) -> str:
        """The progress line: step, update-phase rate and ETA (or what is missing), and the status
        numbers."""
        eta = self.meter.eta(step, self.total)
        return (
            f"step {step}/{self.total} ({100 * step / self.total:.1f}%) | "
            f"{self.meter.rate_text(step)} | "
            f"eta {hms(eta)} | {self.status.text()}"
        )

    def progress(self, step: int) -> None:
        now = self.clock()
        self.meter.add(now, step)
        if self.quiet or now - self._last_print < self.every_s:
            return
        self._last_print = now
        self._print(self.line(step))

    def episode_finished(self, row: dict[str, Any]) -> None:
        self.status.episode(row)

    def evaluated(self, row: dict[str, Any]) -> None:
        self.status.evaluation(float(row["mean_return"]))
        if not self.quiet:
            self._print(
                f"eval at step {row['step']}: {row['mean_return']:.1f} ± {row['std_return']:.1f} "
                f"over {row['episodes']} episodes"
            )

    def scalars(self, step: int, values: dict[str, float]) -> None:
        self.status.scalars = values

    def live_scalars(self, step: int, values: dict[str, float]) -> None:
        self.status.scalars = values

    def message(self, text: str) -> None:
        self._print(text)


# The widths the bar line keeps for its numbers ("12.3 steps/s", "10:00:00", "eta 37:00:00"), so
# that on a narrow terminal the experiment id gives way, never a number, and the line does not
# jump as the numbers grow.
RATE_WIDTH, ELAPSED_WIDTH, ETA_WIDTH = 12, 8, 12
MIN_BAR, MAX_BAR, MIN_ID = 8, 40, 8


class ElapsedColumn(ProgressColumn):
    """Time since the bar started as H:MM:SS (rich's own column writes 25 h as '1 day, 1:00:00')."""

    def render(self, task) -> Text:
        return Text(hms(task.elapsed))


class RichProgress(PlainProgress):
    """A rich bar (experiment id, steps done/total, steps/s, elapsed, ETA), status numbers below,
    laid out anew at each refresh for the terminal's width (80 columns and up)."""

    def __init__(self, total: int, console=None) -> None:
        super().__init__(total)
        self.refresh_s = 0.25  # the Live display redraws 4x/s
        self.console = console or Console()
        self.experiment_id = "train"
        self.bar_column = BarColumn(bar_width=MAX_BAR)
        # rate and ETA come from our RateMeter (update phase only), not from rich's own estimate
        # over all steps
        self.bar = Progress(
            TextColumn(
                "{task.description}", style="bold", markup=False, table_column=Column(no_wrap=True)
            ),
            self.bar_column,
            MofNCompleteColumn(table_column=Column(no_wrap=True)),
            TextColumn(
                "{task.fields[rate]}", table_column=Column(min_width=RATE_WIDTH, no_wrap=True)
            ),
            ElapsedColumn(
                table_column=Column(min_width=ELAPSED_WIDTH, justify="right", no_wrap=True)
            ),
            TextColumn(
                "eta {task.fields[eta]}", table_column=Column(min_width=ETA_WIDTH, no_wrap=True)
            ),
            console=self.console,
        )
        self.task = self.bar.add_task("train", total=total, rate="warm-up", eta="-")
        self.status_text = Text("")
        self.live = Live(
            Group(self.bar, self.status_text), console=self.console, refresh_per_second=4
        )
        self._last_update = 0.0

    def __enter__(self) -> "RichProgress":
        self.live.start()
        return self

    def __exit__(self, *exc) -> None:
        self.live.stop()

    def _print(self, text: str) -> None:
        self.console.print(text, markup=False, highlight=False)

    def _print_header(self, fields: list[str]) -> None:
        for line in pack_fields(fields, self.console.width, " "):
            self._print(line)

    def run_started(self, run_dir: Path, cfg, start_step: int) -> None:
        self.experiment_id = cfg.experiment_id
        super().run_started(run_dir, cfg, start_step)
        self._refresh(start_step)

    def _id_and_bar_widths(self, rate: str, eta: str) -> tuple[int, int]:
        """What the numbers leave of the terminal's width, for the experiment id and the bar."""
        elapsed = hms(self.bar.tasks[0].elapsed)
        numbers = (
            2 * len(str(self.total))
            + 1
            + max(RATE_WIDTH, len(rate))
            + max(ELAPSED_WIDTH, len(elapsed))
            + max(ETA_WIDTH, len("eta " + eta))
        )
        rest = self.console.width - numbers - 5  # one space between each two of the six columns
        id_width = min(len(self.experiment_id), max(MIN_ID, rest - MIN_BAR))
        return id_width, max(1, min(MAX_BAR, rest - id_width))

    def _refresh(self, step: int) -> None:
        rate, eta = self.meter.rate_text(step), hms(self.meter.eta(step, self.total))
        id_width, self.bar_column.bar_width = self._id_and_bar_widths(rate, eta)
        self.bar.update(
            self.task,
            completed=step,
            rate=rate,
            eta=eta,
            description=shorten_middle(self.experiment_id, id_width),
        )
        self.status_text.plain = "\n".join(
            pack_fields(self.status.fields(), self.console.width, " | ", indent="  ")
        )

    def restored(self, state: dict[str, Any]) -> None:
        self.status.restore(state)
        self._refresh(state["step"])

    def progress(self, step: int) -> None:
        now = self.clock()
        self.meter.add(now, step)
        if (
            now - self._last_update < 0.2
        ):  # the display redraws 4x/s; updating more often only costs time
            return
        self._last_update = now
        self._refresh(step)

    def evaluated(self, row: dict[str, Any]) -> None:
        self.status.evaluation(float(row["mean_return"]))
        self._print(
            f"eval at step {row['step']}: {row['mean_return']:.1f} ± {row['std_return']:.1f}"
        )

    def run_finished(self, summary: dict[str, Any]) -> None:
        self._refresh(summary["step"])


def make_progress(total: int, quiet: bool, stream=None):
    """rich on an interactive terminal, plain lines otherwise, almost nothing with --quiet."""
    stream = stream or sys.stdout
    if quiet:
        return PlainProgress(total, stream=stream, quiet=True)
    if stream.isatty():
        return RichProgress(total)
    return PlainProgress(total, stream=stream)
