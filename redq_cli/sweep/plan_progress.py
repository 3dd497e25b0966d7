"""Where a sweep plan stands, from its records: each part's runs finished, carried or not begun, the
CPUs and commits they trained on, and with a rate file what is left of it in core-hours
(`redq records progress RECORDS --plan FILE [--rates FILE]`). Read-only but for recovering what a
killed `records save` left (sweep/record_folder.py)."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from redq_cli.algo.config import RunConfig
from redq_cli.analysis.rate_clock import RateClock
from redq_cli.checks import is_integer
from redq_cli.runs.durable import json_text
from redq_cli.runs.folders import default_run_name
from redq_cli.runs.lock import folders_locked
from redq_cli.runs.reading import read_json
from redq_cli.sweep.plan import SweepPlan, load_plan, plan_configs
from redq_cli.sweep.record_folder import record_entries, record_problem, recover
from redq_cli.train.rate_cache import training_steps_left


@dataclass
class PartState:
    name: str
    about: str
    runs: list[str]
    finished: list[str] = field(default_factory=list)
    carried: dict[str, int] = field(default_factory=dict)  # run -> step it was carried at
    cpus: set[str] = field(default_factory=set)
    commits: set[str] = field(default_factory=set)
    other_cpu_resumes: list[str] = field(
        default_factory=list
    )  # runs resumed on another CPU than they began on
    left_core_hours: Optional[float] = (
        None  # training left in its unfinished runs, on a rate file's clock
    )
    refused: dict[str, str] = field(
        default_factory=dict
    )  # run -> why its record is incomplete or unreadable

    @property
    def done(self) -> bool:
        return len(self.finished) == len(self.runs)


def core_hours_left(cfg: RunConfig, done_step: int, clock: RateClock) -> float:
    """A run's training left from `done_step` at the clock's seconds per step and threads (the
    steps as the sweep's estimate counts them)."""
    seconds = clock.seconds_per_step_of(cfg, default_run_name(cfg))
    return training_steps_left(cfg, done_step) * seconds * clock.threads / 3600.0


def part_states(
    records_dir: Path, plan: SweepPlan, clock: Optional[RateClock] = None
) -> list[PartState]:
    """Each part of the plan, with what its runs' records say (and with `clock`, what is left)."""
    states = []
    for part in plan.parts:
        configs = plan_configs(plan, None, {}, part=part.name)
        names = [default_run_name(c) for c in configs]
        state = PartState(part.name, part.about, names)
        for name in names:
            record = records_dir / name
            if not os.path.lexists(record):
                continue  # not begun
            problem = record_problem(record)
            if problem is None and (record / "status.json").is_symlink():
                problem = "its status.json is a symbolic link; records copy plain files only"
            if (
                problem is not None
            ):  # the same records `records restore` refuses: never read through
                state.refused[name] = problem
                continue
            status = read_json(record / "status.json")
            listed = status.get("sessions")
            sessions = (
                [s for s in listed if isinstance(s, dict)] if isinstance(listed, list) else []
            )
            cpus = [
                str(s["machine"].get("cpu") if isinstance(s.get("machine"), dict) else None)
                for s in sessions
            ]
            state.cpus.update(cpus)
            state.commits.update(str(s.get("commit"))[:7] for s in sessions if s.get("commit"))
            if len(set(cpus)) > 1:
                state.other_cpu_resumes.append(name)
            if status.get("state") == "finished":
                state.finished.append(name)
            elif (records_dir / name / "checkpoints" / "latest").is_file():
                step = status.get("step")
                state.carried[name] = int(step) if is_integer(step) else 0
        if clock is not None:
            state.left_core_hours = sum(
                core_hours_left(cfg, state.carried.get(name, 0), clock)
                for cfg, name in zip(configs, names)
                if name not in state.finished
            )
        states.append(state)
    return states


HEADINGS = ("part", "about")  # the first two columns' headings: what a plan calls them


def progress_markdown(
    states: list[PartState], clock: Optional[RateClock] = None, headings=HEADINGS
) -> str:
    """The parts as a Markdown table, then the totals; `headings` names the first two columns."""
    left_head = " core-hours left |" if clock else ""
    part, about = headings
    lines = [
        f"| {part} | {about} | runs finished | carried (step) | CPUs | commits |{left_head}",
        "| --- | --- | ---: | --- | --- | --- |" + (" ---: |" if clock else ""),
    ]
    for s in states:
        carried = ", ".join(f"{n} ({k:,})" for n, k in s.carried.items()) or "-"
        left = f" {s.left_core_hours:.1f} |" if clock else ""
        lines.append(
            f"| {s.name}{' (done)' if s.done else ''} | {s.about} | "
            f"{len(s.finished)}/{len(s.runs)} | {carried} | {', '.join(sorted(s.cpus)) or '-'} | "
            f"{', '.join(sorted(s.commits)) or '-'} |{left}"
        )
    finished = sum(len(s.finished) for s in states)
    carried_runs = sum(len(s.carried) for s in states)
    total = (
        f"{finished} of {sum(len(s.runs) for s in states)} runs finished, {carried_runs} carried"
    )
    if clock:
        total += (
            f"; {sum(s.left_core_hours or 0.0 for s in states):.1f} core-hours left {clock.label}, "
            "one thread per run, from each carried run's step"
        )
    lines += ["", f"In all: {total}."]
    resumed = [n for s in states for n in s.other_cpu_resumes]
    if resumed:
        lines.append("")
        lines.append(
            "Resumed on another CPU than they began on (a legitimate continuation, not a "
            "bit-exact one): " + ", ".join(resumed) + "."
        )
    return "\n".join(lines)


def progress_command(
    records_dir: Path,
    plan_file: Path,
    markdown: bool,
    rates: Optional[Path] = None,
    say=print,
    complain=lambda text: print(f"error: {text}", file=sys.stderr),
    headings=HEADINGS,
) -> int:
    """Print where the plan stands; exit 1 (after the table, the records named) when a record of a
    part's run is incomplete or unreadable."""
    record_entries(records_dir)  # a real folder, else one line (exit 2)
    plan = load_plan(plan_file)
    clock = RateClock.load(rates) if rates is not None else None
    with folders_locked(records_dir):
        recover(records_dir, lambda text: print(text, file=sys.stderr))
        states = part_states(records_dir, plan, clock)
    if markdown:
        say(progress_markdown(states, clock, headings))
    else:
        say(
            json_text(
                [
                    {
                        "part": s.name,
                        "about": s.about,
                        "runs": s.runs,
                        "finished": s.finished,
                        "carried": s.carried,
                        "cpus": sorted(s.cpus),
                        "commits": sorted(s.commits),
                        "done": s.done,
                        "left_core_hours": s.left_core_hours,
                        "refused": s.refused,
                    }
                    for s in states
                ],
                "the parts' JSON document",
            )
        )
    refused = {name: why for s in states for name, why in s.refused.items()}
    for name, why in refused.items():
        print(f"refused {records_dir / name}: {why}; counted as not begun", file=sys.stderr)
    if refused:
        complain(
            f"{len(refused)} records in {records_dir} are incomplete or unreadable: "
            + ", ".join(refused)
        )
    return 1 if refused else 0
