"""Where a study stands, from its records: each chapter's runs finished, carried or not begun, and the
CPUs and commits they trained on (`redq records chapters RECORDS --env lunar`)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from redq_cli.runs.folders import default_run_name
from redq_cli.runs.reading import read_json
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

    @property
    def done(self) -> bool:
        return len(self.finished) == len(self.runs)


def chapter_states(records_dir: Path, env: str) -> list[ChapterState]:
    """Each chapter of the study on `env`, with what its runs' records say."""
    states = []
    for chapter in study_chapters(short_name(resolve_env(env).env_id)):
        names = [default_run_name(c) for c in preset_configs("study", [env], None, {}, chapter=chapter.name)]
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
        states.append(state)
    return states


def chapters_markdown(states: list[ChapterState]) -> str:
    lines = ["| chapter | what it decides | runs finished | carried (step) | CPUs | commits |",
             "| --- | --- | ---: | --- | --- | --- |"]
    for s in states:
        carried = ", ".join(f"{n} ({k:,})" for n, k in s.carried.items()) or "-"
        lines.append(f"| {s.name}{' (done)' if s.done else ''} | {s.decides} | {len(s.finished)}/{len(s.runs)} | "
                     f"{carried} | {', '.join(sorted(s.cpus)) or '-'} | {', '.join(sorted(s.commits)) or '-'} |")
    resumed = [n for s in states for n in s.other_cpu_resumes]
    if resumed:
        lines.append("")
        lines.append("Resumed on another CPU than they began on (a legitimate continuation, not a bit-exact one): "
                     + ", ".join(resumed) + ".")
    return "\n".join(lines)


def chapters_command(records_dir: Path, env: str, markdown: bool) -> int:
    states = chapter_states(records_dir, env)
    if markdown:
        print(chapters_markdown(states))
    else:
        print(json.dumps([{"chapter": s.name, "decides": s.decides, "runs": s.runs, "finished": s.finished,
                           "carried": s.carried, "cpus": sorted(s.cpus), "commits": sorted(s.commits),
                           "done": s.done} for s in states], indent=2))
    return 0
