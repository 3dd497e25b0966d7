"""The live overview of a sweep: every run's status, step, steps/s, last-100 return and ETA.

A rich Live table on a terminal (the only Live display in the sweep process:
workers run quiet), plain lines when stdout is not a terminal.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Optional

from rich.console import Console
from rich.live import Live
from rich.table import Table

from redq_cli.analysis.listing import STATUS_STYLE
from redq_cli.formatting import format_optional, hms
from redq_cli.train.progress import RateMeter


@dataclass
class OverviewRow:
    name: str
    steps: int
    status: str = "pending"
    step: int = 0
    last100: Optional[float] = None
    error: Optional[str] = None
    # Rate over the last minute, so the fast random warm-up does not skew the ETA for long; workers
    # report about once a second, so a second of samples is enough to measure.
    meter: RateMeter = field(
        default_factory=lambda: RateMeter(window_s=60.0, min_span_s=1.0, resolution_s=0.0)
    )

    def update(self, step: int, last100: Optional[float], at: float) -> None:
        self.meter.add(at, step)
        self.step = max(self.step, step)
        if last100 is not None:
            self.last100 = last100

    @property
    def rate(self) -> Optional[float]:
        return self.meter.rate()

    @property
    def eta_s(self) -> Optional[float]:
        return self.meter.eta(self.step, self.steps)


class SweepOverview:
    """Every run of a sweep: a rich Live table on a terminal, plain lines otherwise.

    The table fits 26 runs (Table 1 on both envs) on one screen; on a smaller
    terminal finished and pending runs fold into one summary line.
    """

    def __init__(
        self, title: str, rows: list[OverviewRow], stream=None, heartbeat_s: float = 60.0
    ) -> None:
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
            self.console = Console(file=self.stream)
            self.live = Live(
                self.table(), console=self.console, refresh_per_second=2, transient=False
            )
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
            self._line(
                f"{name}: {'resumed at step ' + str(start_step) if start_step else 'started'}"
            )
        elif kind == "progress":
            step, last100, at = args
            row.update(int(step), last100, at)
        elif kind == "done":
            result = args[0]
            row.status = result["status"]
            row.step = int(result.get("step") or row.step)
            row.last100 = result.get("last100", row.last100)
            row.error = result.get("error")
            detail = (
                f"FAILED: {row.error}"
                if row.status == "failed"
                else (f"{row.status} at step {row.step}, last100 {format_optional(row.last100)}")
            )
            self._line(f"[{self.finished_count}/{len(self.rows)}] {name}: {detail}")
        self.refresh()

    @property
    def finished_count(self) -> int:
        return sum(
            r.status in ("finished", "skipped", "failed", "interrupted", "damaged")
            for r in self.rows.values()
        )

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
                    self._line(
                        f"  {r.name}: step {r.step}/{r.steps}, {rate} steps/s, "
                        f"last100 {format_optional(r.last100)}, eta {hms(r.eta_s)}"
                    )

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
        rows = list(self.rows.values())
        hidden: list[OverviewRow] = []
        height = self.console.height if self.console is not None else 100
        if not full and len(rows) + 6 > height:  # keep what changes on screen
            shown = [r for r in rows if r.status not in ("finished", "skipped", "pending")]
            hidden = [r for r in rows if r not in shown]
            rows = shown
        table = Table(
            title=f"{self.title}  ({self.summary()})",
            title_justify="left",
            show_edge=False,
            pad_edge=False,
            header_style="bold",
            expand=False,
        )
        table.add_column("run", no_wrap=True, overflow="ellipsis", max_width=48)
        table.add_column("status", no_wrap=True)
        for col in ("step", "steps/s", "last100", "eta"):
            table.add_column(col, justify="right", no_wrap=True)
        for r in rows:
            style = STATUS_STYLE.get(r.status, "")
            table.add_row(
                r.name,
                f"[{style}]{r.status}[/]" if style else r.status,
                f"{r.step}/{r.steps}",
                "-" if r.rate is None else f"{r.rate:.1f}",
                format_optional(r.last100),
                hms(r.eta_s) if r.status == "running" else "-",
            )
        notes = [f"{r.name}: {r.error}" for r in self.rows.values() if r.status == "failed"][:3]
        if hidden:
            notes.append(f"{len(hidden)} finished or pending runs not shown (terminal too small)")
        if notes:
            table.caption = "\n".join(notes)
            table.caption_justify = "left"
        return table
