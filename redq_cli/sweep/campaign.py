"""Where a study stands, from its records: each chapter's runs finished, carried or not begun, the
CPUs and commits they trained on, and with a rate file what is left of it in core-hours
(`redq records chapters RECORDS --env lunar [--rates FILE]`)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from redq_cli.algo.config import RunConfig
from redq_cli.analysis.rate_clock import RateClock
from redq_cli.runs.folders import default_run_name
from redq_cli.runs.reading import read_json
from redq_cli.sweep.estimate import training_steps_left
from redq_cli.sweep.grid import preset_configs
from redq_cli.sweep.presets import study_chapters
from redq_cli.algo.envs import resolve_env, short_name


@dataclass
class ChapterState:
    name: str
    decides: str
    runs: list[str]
    finished: list[str] = field(default_factory=list)
    carried: dict[str, int] = field(default_factory=dict)  # run -> step it was carried at
    cpus: set[str] = field(default_factory=set)
    commits: set[str] = field(default_factory=set)
    other_cpu_resumes: list[str] = field(default_factory=list)  # runs resumed on another CPU than they began on
    left_core_hours: Optional[float] = None  # training left in its unfinished runs, on a rate file's clock

    @property
    def done(self) -> bool:
        return len(self.finished) == len(self.runs)


def core_hours_left(cfg: RunConfig, done_step: int, clock: RateClock) -> float:
    """A run's training left from `done_step` at the clock's seconds per step and threads (the steps as the
    sweep's estimate counts them)."""
    seconds = clock.seconds_per_step_of(cfg, default_run_name(cfg))
    return training_steps_left(cfg, done_step) * seconds * clock.threads / 3600.0


def chapter_states(records_dir: Path, env: str, clock: Optional[RateClock] = None) -> list[ChapterState]:
    """Each chapter of the study on `env`, with what its runs' records say (and with `clock`, what is left)."""
    states = []
    for chapter in study_chapters(short_name(resolve_env(env).env_id)):
        configs = preset_configs("study", [env], None, {}, chapter=chapter.name)
        names = [default_run_name(c) for c in configs]
        state = ChapterState(chapter.name, chapter.decides, names)
        for name in names:
            status_file = records_dir / name / "status.json"
            if not status_file.is_file() or status_file.is_symlink():
                continue
            status = read_json(status_file)
            sessions = [s for s in status.get("sessions") or [] if isinstance(s, dict)]
            cpus = [str((s.get("machine") or {}).get("cpu")) for s in sessions]
            state.cpus.update(cpus)
            state.commits.update(str(s.get("commit"))[:7] for s in sessions if s.get("commit"))
            if len(set(cpus)) > 1:
                state.other_cpu_resumes.append(name)
            if status.get("state") == "finished":
                state.finished.append(name)
            elif (records_dir / name / "checkpoints" / "latest").is_file():
                state.carried[name] = int(status.get("step") or 0)
        if clock is not None:
            state.left_core_hours = sum(core_hours_left(cfg, state.carried.get(name, 0), clock)
                                        for cfg, name in zip(configs, names) if name not in state.finished)
        states.append(state)
    return states


def chapters_markdown(states: list[ChapterState], clock: Optional[RateClock] = None) -> str:
    left_head = " core-hours left |" if clock else ""
    lines = [f"| chapter | what it decides | runs finished | carried (step) | CPUs | commits |{left_head}",
             "| --- | --- | ---: | --- | --- | --- |" + (" ---: |" if clock else "")]
    for s in states:
        carried = ", ".join(f"{n} ({k:,})" for n, k in s.carried.items()) or "-"
        left = f" {s.left_core_hours:.1f} |" if clock else ""
        lines.append(f"| {s.name}{' (done)' if s.done else ''} | {s.decides} | {len(s.finished)}/{len(s.runs)} | "
                     f"{carried} | {', '.join(sorted(s.cpus)) or '-'} | {', '.join(sorted(s.commits)) or '-'} |{left}")
    finished = sum(len(s.finished) for s in states)
    carried_runs = sum(len(s.carried) for s in states)
    total = f"{finished} of {sum(len(s.runs) for s in states)} runs finished, {carried_runs} carried"
    if clock:
        total += (f"; {sum(s.left_core_hours or 0.0 for s in states):.1f} core-hours left {clock.label}, "
                  "one thread per run, from each carried run's step")
    lines += ["", f"In all: {total}."]
    resumed = [n for s in states for n in s.other_cpu_resumes]
    if resumed:
        lines.append("")
        lines.append("Resumed on another CPU than they began on (a legitimate continuation, not a bit-exact one): "
                     + ", ".join(resumed) + ".")
    return "\n".join(lines)


def chapters_command(records_dir: Path, env: str, markdown: bool, rates: Optional[Path] = None) -> int:
    clock = RateClock.load(rates) if rates is not None else None
    states = chapter_states(records_dir, env, clock)
    if markdown:
        print(chapters_markdown(states, clock))
    else:
        print(json.dumps([{"chapter": s.name, "decides": s.decides, "runs": s.runs, "finished": s.finished,
                           "carried": s.carried, "cpus": sorted(s.cpus), "commits": sorted(s.commits),
                           "done": s.done, "left_core_hours": s.left_core_hours} for s in states], indent=2))
    return 0
