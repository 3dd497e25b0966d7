"""`redq plot --rates FILE`: every wall-clock figure on one clock, a rate file's seconds per step.

A study's runs train on different machines and days, often two at a time,
so their measured training hours do not compare. A rate file holds the
seconds per env step of every configuration, measured side by side on one
machine in one go (the JSON document from_document reads: settings.cpu and
threads, machine.measured_at, seconds_per_step and rate_keys by experiment
id; this repository's study writes its own with study/rates.py). With it, a run's time axis
becomes its steps after the random warm-up (which costs almost nothing)
times its configuration's rate; Figure 4, the hours to a threshold and the
return against hours all use that clock. The hours each run measured stay
beside the predicted ones in the summary (never replaced), with the
prediction's error where the run trained only on the rate file's CPU.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.cost import rate_key
from redq_cli.analysis.listing import RunRecord
from redq_cli.analysis.summary import run_setups
from redq_cli.checks import need_dict, need_float, need_int, need_str
from redq_cli.errors import RunError
from redq_cli.runs.config_format import config_from_record
from redq_cli.runs.reading import read_json


@dataclass(frozen=True)
class RateClock:
    source: str  # the rate file's name, for labels
    cpu: str
    threads: int
    measured_at: str
    seconds_per_step: dict[str, float]  # rate key (algo/cost.py) -> seconds per env step
    names: dict[str, str]  # rate key -> the configuration it was measured as

    @classmethod
    def load(cls, path: Path) -> "RateClock":
        """Read and check a rate file; a damaged or old one (without rate keys) is a one-line
        ConfigError."""
        try:
            data = read_json(Path(path))
        except RunError as exc:
            raise ConfigError(f"--rates: {exc}") from None
        return cls.from_document(data, Path(path).name, where=str(path))

    @classmethod
    def from_document(cls, data: Any, source: str, where: Optional[str] = None) -> "RateClock":
        """A rate file's document (as study/rates.py writes it), checked; `source` names it in
        labels, `where` (default: `source`) in errors."""
        try:
            data = need_dict(data, "the file")
            settings = need_dict(data.get("settings"), "settings")
            machine = need_dict(data.get("machine"), "machine")
            per_step = need_dict(data.get("seconds_per_step"), "seconds_per_step")
            keys = need_dict(
                data.get("rate_keys"),
                "rate_keys (written by study/rates.py, and by bench/study_rates.py since 0.3)",
            )
            seconds, names = {}, {}
            for exp_id, key in keys.items():
                seconds[need_str(key, f"rate_keys.{exp_id}")] = need_float(
                    per_step.get(exp_id), f"seconds_per_step.{exp_id}", minimum=1e-9
                )
                names[key] = exp_id
            return cls(
                source,
                need_str(settings.get("cpu"), "settings.cpu"),
                need_int(settings.get("threads"), "settings.threads", minimum=1),
                need_str(machine.get("measured_at"), "machine.measured_at"),
                seconds,
                names,
            )
        except ValueError as exc:
            raise ConfigError(f"--rates {where or source}: {exc}") from None

    @property
    def label(self) -> str:
        return (
            f"at the {self.cpu} rates of {self.source} "
            f"(measured side by side, {self.measured_at[:10]})"
        )

    def seconds_per_step_of(self, cfg: RunConfig, what: str) -> float:
        """The seconds per env step of `cfg`'s configuration; `what` names the run in the error."""
        key = rate_key(cfg, self.threads)
        if key not in self.seconds_per_step:
            raise ConfigError(
                f"--rates {self.source} has no rate for {what}; it has "
                f"{', '.join(sorted(self.names.values()))}"
            )
        return self.seconds_per_step[key]

    def seconds_of(self, run: RunRecord) -> float:
        cfg = config_from_record(run.config, source=str(run.path))
        return self.seconds_per_step_of(cfg, f"{run.name} ({run.experiment_id} on {run.env_id})")

    def hours_at(self, run: RunRecord, steps) -> np.ndarray:
        """Predicted training hours when the run had done `steps` env steps."""
        warm_up = int(run.config.get("start_steps") or 0)
        return (
            np.maximum(np.asarray(steps, dtype=np.float64) - warm_up, 0.0)
            * self.seconds_of(run)
            / 3600.0
        )

    def retime(self, run: RunRecord) -> RunRecord:
        """The run with its CSVs' time_s and its figure hours on this clock (train_hours stays
        measured)."""
        tables = {}
        for name in ("episodes", "evals"):
            table = dict(getattr(run, name))
            if len(table.get("step", ())):
                table["time_s"] = self.hours_at(run, table["step"]) * 3600.0
            tables[name] = table
        end = float(self.hours_at(run, [run.step_done])[0])
        return dataclasses.replace(run, predicted_hours=end, **tables)


def hours_check(runs: list[RunRecord], clock: RateClock) -> list[dict[str, Any]]:
    """Per run: the hours it measured, the hours the clock predicts, and the error on the clock's
    CPU only."""
    rows = []
    for run in runs:
        measured, predicted = run.train_hours, run.predicted_hours
        cpus = sorted({str(setup["cpu"]) for setup in run_setups(run) if setup.get("cpu")})
        same_cpu = cpus == [clock.cpu]
        error: Optional[float] = None
        if same_cpu and measured and predicted is not None:
            error = predicted / measured - 1.0
        rows.append(
            {
                "run": run.name,
                "cpus": cpus,
                "measured_hours": measured,
                "predicted_hours": predicted,
                "error": error,
            }
        )
    return rows


def hours_check_markdown(rows: list[dict[str, Any]], clock: RateClock) -> str:
    lines = [
        f"| run | trained on | train hours (measured) | hours {clock.label} | error |",
        "| --- | --- | ---: | ---: | ---: |",
    ]
    for r in rows:
        measured = "-" if r["measured_hours"] is None else f"{r['measured_hours']:.2f}"
        error = f"{r['error']:+.0%}" if r["error"] is not None else "other CPU"
        lines.append(
            f"| {r['run']} | {', '.join(r['cpus']) or '?'} | {measured} | "
            f"{r['predicted_hours']:.2f} | {error} |"
        )
    return "\n".join(lines)
