"""What the bench scripts share: the repository on sys.path, their common flags, same-round timing,
and results documents that say on which machine and commit they were measured.

A script in bench/ starts with `import common` (Python puts the script's own
folder on sys.path), which also makes `redq_cli` importable from this checkout
without an install. Timing rules that every comparison here follows:

- learners take turns in rounds in a rotating order (`in_rotating_rounds`), so
  a disturbance of a shared machine hits each of them alike;
- a speed-up is the median over rounds of ratios taken within one round
  (`same_round_speedup`), never a ratio of two separately measured rates.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

STEPS_HELP = "timed env steps per learner per round [default: about 200 critic updates]"


# ---------------------------------------------------------------------------- flags


def make_parser(doc: str) -> argparse.ArgumentParser:
    """A parser whose description is the first paragraph of the script's docstring, its lines
    joined (a summary wrapped at 100 columns reads as one line)."""
    return argparse.ArgumentParser(description=first_paragraph(doc))


def first_paragraph(doc: str) -> str:
    """The lines of `doc` up to its first blank line, joined by single spaces."""
    return " ".join(doc.strip().split("\n\n", 1)[0].split())


def add_learner_args(
    p: argparse.ArgumentParser,
    env: str = "bipedal",
    algos: tuple[str, ...] = ("redq", "sac"),
    precision: bool = True,
) -> None:
    """--env, --algo, -N, -M, -G (and --precision): which configuration a script times."""
    p.add_argument("--env", default=env, help=f"env alias or Gymnasium id [default: {env}]")
    p.add_argument(
        "--algo", default=algos[0], choices=list(algos), help=f"preset [default: {algos[0]}]"
    )
    p.add_argument("-N", type=int, default=None, help="critics [default: from --algo]")
    p.add_argument("-M", type=int, default=None, help="target-subset size [default: from --algo]")
    p.add_argument(
        "-G", type=int, default=None, help="critic updates per env step [default: from --algo]"
    )
    if precision:
        p.add_argument(
            "--precision",
            default="fp32",
            choices=["fp32", "bf16"],
            help="precision of the hidden-layer matrix products [default: fp32]",
        )


def add_timing_args(
    p: argparse.ArgumentParser, rounds: Optional[int] = 5, json_out: bool = True
) -> None:
    """--steps, --rounds, --threads, --json: how long and on how many threads a script times.

    rounds=None leaves out --rounds (a script that times once), json_out=False leaves out --json.
    """
    p.add_argument("--steps", type=int, default=None, help=STEPS_HELP)
    if rounds is not None:
        p.add_argument(
            "--rounds", type=int, default=rounds, help=f"timing rounds [default: {rounds}]"
        )
    p.add_argument(
        "--threads", type=int, default=0, help="torch threads (0: torch's default) [default: 0]"
    )
    if json_out:
        p.add_argument(
            "--json",
            action="store_true",
            help="print one JSON document instead of a table [default: off]",
        )


def name_and_settings(name: str, bases, settings: dict[str, dict]) -> tuple[str, dict]:
    """A learner named `base+extra+...` (compare.py's `bf16+compile`, whole_update.py's
    `autograd+compile`) -> (base, every extra's run settings merged); ValueError for a base or an
    extra not listed."""
    base, *extras = name.strip().split("+")
    if base not in bases or any(extra not in settings for extra in extras):
        raise ValueError(name)
    return base, {k: v for extra in extras for k, v in settings[extra].items()}


def default_steps(utd: int) -> int:
    """Timed env steps that make about 200 critic updates (at least 2)."""
    return max(2, 200 // utd)


def ring_buffer_size(cfg) -> int:
    """A small replay buffer for timing: once full it stays the same size, so rounds stay alike."""
    return cfg.start_steps + 10_000


def log(text: str) -> None:
    """Progress for the person waiting, on stderr, so that stdout stays one table or one JSON
    document."""
    print(text, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- timing


def time_calls(fn: Callable[[], Any], repeats: int) -> float:
    """Wall seconds of `repeats` calls of fn, back to back."""
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return time.perf_counter() - start


def in_rotating_rounds(
    jobs: dict[str, Callable[[], float]],
    rounds: int,
    after_round: Callable[[int, dict[str, list[float]]], None],
) -> dict[str, list[float]]:
    """Each job's result per round; the order rotates so that a disturbance of the machine hits
    every job alike."""
    results: dict[str, list[float]] = {name: [] for name in jobs}
    names = list(jobs)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            results[name].append(jobs[name]())
        after_round(r, results)
    return results


def same_round_speedup(baseline_times: list[float], our_times: list[float]) -> float:
    """Median over rounds of (baseline time / our time), each ratio taken within one round."""
    return statistics.median(theirs / ours for theirs, ours in zip(baseline_times, our_times))


# ---------------------------------------------------------------------------- results


def _commit() -> Optional[str]:
    """This checkout's commit, with "-dirty" when the working tree has changes; None outside git."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=10,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    if head.returncode != 0:
        return None
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def machine_info() -> dict[str, Any]:
    """Where and when a result was measured: CPU, cores, load, torch build and threads, GPU,
    commit."""
    import torch

    from redq_cli.cpu_kind import cpu_kind
    from redq_cli.train.machine import cpu_model

    info: dict[str, Any] = {
        "cpu": cpu_model(),
        "cpu_kind": cpu_kind()["label"],
        "cores": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "commit": _commit(),
        "measured_at": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    if hasattr(os, "getloadavg"):
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def results_document(settings: dict[str, Any], **sections: Any) -> dict[str, Any]:
    """{"machine": ..., "settings": ..., **sections}: a result that says where it came from."""
    return {"machine": machine_info(), "settings": settings, **sections}


def write_json(path: Path, document: Any) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document, indent=2) + "\n")
    return path
