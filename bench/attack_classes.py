"""The second pass's attack classes (docs/reliability.md), run by bench/attacks.py beside the first
pass's.

Each `Attack` damages a fresh copy of the small run (or builds what it needs beside it), runs one or
more commands, and adds its own check to the common ones (exit code, no traceback, no hang, the
`outside/` folder untouched). `ok` is the set of exit codes that keep the promise for that attack
(a full disk is a run-time failure: exit 1 with a message, never 0).
"""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from attack_checks import (
    checkpointless_run_in_sweep,
    config_unchanged,
    distinct_outputs,
    eval_lines,
    fifo,
    lock_text,
    make_sweep_folder,
    newer_format,
    non_zero_with_message,
    nothing,
    nothing_renamed,
    one_sweep_folder_per_run,
    playable_or_absent,
    relink,
    resumable_after_sigterm,
    scores_shown,
    sweep_run_tensorboard_linked,
    toml,
    write_template_config,
)


@dataclass
class Attack:
    name: str
    klass: str
    setup: Callable[[Path, Path], None]
    command: list[str]  # `redq` arguments, or ["python", CODE] for the Python API
    ok: tuple[int, ...] = (0, 2)
    check: Optional[Callable[[Path, Path, list], list[str]]] = (
        None  # (run, outside, results) -> problems
    )
    copies: int = 1  # that many copies of the command at once
    limits: dict = field(
        default_factory=dict
    )  # resource limits of the process (RLIMIT_FSIZE, RLIMIT_AS)
    signal_after: Optional[tuple[str, int]] = (
        None  # ("start", SIGINT): at start-up; ("folder", SIGTERM)
    )
    env: dict = field(default_factory=dict)
    then: Optional[list[str]] = None  # a follow-up command whose result counts too (e.g. resume)


SWEEP = [
    "sweep",
    "--algo",
    "sac",
    "--env",
    "Pendulum-v1",
    "--seeds",
    "3",
    "--steps",
    "300",
    "--start-steps",
    "256",
    "--batch-size",
    "64",
    "--hidden",
    "32,32",
    "--save-every",
    "100",
    "--eval-every",
    "0",
    "--eval-episodes",
    "1",
    "--name",
    "sw",
    "--runs-dir",
    "{runs}",
    "--workers",
    "1",
]
EVAL = ["eval", "{run}", "--episodes", "1", "--max-steps", "5"]
RENDER = ["render", "{run}", "--max-steps", "20"]
TRAIN = [
    "train",
    "Pendulum-v1",
    "--algo",
    "sac",
    "--steps",
    "300",
    "--start-steps",
    "256",
    "--batch-size",
    "64",
    "--hidden",
    "32,32",
    "--runs-dir",
    "{runs}/new",
    "--quiet",
]
FULL_DISK = {
    "RLIMIT_FSIZE": 8192
}  # every file the process (and ffmpeg) writes stops at 8 KiB, as on a full disk

API = """
import sys, numpy as np
from redq_cli import api
from redq_cli.errors import ConfigError, RunError
run = sys.argv[1]
try:
    {code}
except (ConfigError, RunError) as exc:
    print(f"error: {{exc}}"); sys.exit(2)
"""


def api_call(code: str) -> list[str]:
    return ["python", API.format(code=code)]


ATTACKS = [
    # a result reported that is not there
    # (a video that fits in the limit is a success; the check is that no unreadable file is
    # announced)
    Attack(
        "render mp4 on a full disk",
        "result reported",
        nothing,
        ["render", "{run}", "--max-steps", "200"],
        ok=(0, 1),
        check=playable_or_absent("videos", ".mp4"),
        limits=FULL_DISK,
    ),
    Attack(
        "render --frames on a full disk",
        "result reported",
        nothing,
        ["render", "{run}", "--frames", "--max-steps", "20"],
        ok=(1,),
        check=playable_or_absent("frames", ".png"),
        limits=FULL_DISK,
    ),
    Attack(
        "render --checkpoints reel on a full disk",
        "result reported",
        nothing,
        ["render", "{run}", "--checkpoints", "100,300", "--max-steps", "20"],
        ok=(0, 1),
        check=playable_or_absent("videos", ".mp4"),
        limits=FULL_DISK,
    ),
    Attack(
        "resume --video-every on a full disk",
        "result reported",
        nothing,
        ["resume", "{run}", "--steps", "400", "--video-every", "400", "--quiet"],
        ok=(0, 1),
        check=playable_or_absent("videos", ".mp4"),
        limits={"RLIMIT_FSIZE": 2**20},
    ),
    # concurrent writers lose work
    Attack("four evals at once", "concurrency", nothing, EVAL, copies=4, check=eval_lines(4)),
    # the same race made likely: each of four processes records ten results as fast as it can
    Attack(
        "four processes recording ten evals each",
        "concurrency",
        nothing,
        api_call("for _ in range(10): api.evaluate(run, episodes=1, max_steps=1, record=True)"),
        copies=4,
        check=eval_lines(40),
    ),
    Attack(
        "two renders at once",
        "concurrency",
        nothing,
        RENDER,
        copies=2,
        check=distinct_outputs("videos", ".mp4", 2),
    ),
    Attack(
        "two strips at once",
        "concurrency",
        nothing,
        ["render", "{run}", "--frames", "--max-steps", "20"],
        copies=2,
        check=distinct_outputs("frames", ".png", 2),
    ),
    Attack(
        "two identical sweeps at once",
        "concurrency",
        nothing,
        SWEEP,
        copies=2,
        ok=(0, 2),
        check=one_sweep_folder_per_run,
    ),
    # a refused command still changes the run
    Attack(
        "resume --device cuda:7 (absent)",
        "check then change",
        nothing,
        ["resume", "{run}", "--device", "cuda:7", "--steps", "900"],
        check=config_unchanged,
    ),
    Attack(
        "resume --threads 10^9",
        "check then change",
        nothing,
        ["resume", "{run}", "--threads", "1000000000", "--steps", "900"],
        check=config_unchanged,
    ),
    Attack(
        "resume of a newer checkpoint format",
        "check then change",
        newer_format,
        ["resume", "{run}", "--quiet"],
        ok=(2,),
        check=nothing_renamed,
    ),
    Attack(
        "eval of a newer checkpoint format",
        "check then change",
        newer_format,
        EVAL,
        ok=(2,),
        check=nothing_renamed,
    ),
    Attack(
        "api.train(steps=300.5)",
        "check then change",
        nothing,
        api_call(
            "api.train('Pendulum-v1', 'sac', steps=300.5, runs_dir=run + '/../new'); "
            "print('trained')"
        ),
        ok=(2,),
    ),
    # containment beyond checkpoints/
    Attack(
        "videos/ -> outside (resume --video-every)",
        "containment",
        lambda r, o: relink(r / "videos", o),
        ["resume", "{run}", "--steps", "400", "--video-every", "400", "--quiet"],
    ),
    # `resume` has no --tensorboard; a sweep resuming one of its runs opens that run's tensorboard/
    Attack(
        "tensorboard/ -> outside (sweep --tensorboard resuming a run)",
        "containment",
        sweep_run_tensorboard_linked,
        [
            *SWEEP[: SWEEP.index("--steps")],
            "--steps",
            "400",
            *SWEEP[SWEEP.index("--steps") + 2 :],
            "--tensorboard",
        ],
    ),
    Attack(
        "sweep logs/ -> outside",
        "containment",
        lambda r, o: make_sweep_folder(r, o, "folder"),
        SWEEP,
    ),
    Attack(
        "sweep log file -> outside file",
        "containment",
        lambda r, o: make_sweep_folder(r, o, "file"),
        SWEEP,
    ),
    Attack("sweep .discarded -> outside", "containment", checkpointless_run_in_sweep, SWEEP),
    Attack(
        "eval_results.jsonl a FIFO",
        "containment",
        lambda r, o: fifo(r / "eval_results.jsonl"),
        EVAL,
    ),
    Attack(
        "evals.csv a FIFO (resume)",
        "containment",
        lambda r, o: fifo(r / "evals.csv"),
        ["resume", "{run}", "--steps", "400", "--quiet"],
    ),
    Attack(
        "a video name taken by a link outside",
        "containment",
        lambda r, o: (
            (r / "videos").mkdir(exist_ok=True)
            or (r / "videos" / "SAC_alphaauto-Pendulum-step300-ep0.mp4").symlink_to(o / "notes.txt")
        ),
        RENDER,
    ),
    # hangs and tracebacks
    Attack(
        "--config nested 100000 deep",
        "hangs and tracebacks",
        toml("x = " + "[" * 100_000),
        ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"],
        ok=(2,),
    ),
    Attack(
        "--config with a 5000-digit integer",
        "hangs and tracebacks",
        toml("steps = " + "9" * 5000),
        ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"],
        ok=(2,),
    ),
    Attack(
        "--config /dev/zero (endless)",
        "hangs and tracebacks",
        nothing,
        ["train", "Pendulum-v1", "--config", "/dev/zero", "--print-config"],
        ok=(2,),
        limits={"RLIMIT_AS": 3 * 2**30},
    ),
    Attack(
        "--config a FIFO",
        "hangs and tracebacks",
        lambda r, o: os.mkfifo(r.parent / "opts.toml"),
        ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"],
        ok=(2,),
    ),
    Attack(
        "Ctrl-C during start-up",
        "hangs and tracebacks",
        nothing,
        ["ls", "{runs}"],
        ok=(130,),
        signal_after=("start", signal.SIGINT),
    ),
    Attack(
        "train --threads 10^9",
        "hangs and tracebacks",
        nothing,
        [*TRAIN, "--threads", "1000000000"],
        ok=(2,),
    ),
    # exit codes and messages
    Attack(
        "eval --checkpoint ² (not ASCII)",
        "exit codes",
        nothing,
        [*EVAL, "--checkpoint", "²"],
        ok=(2,),
    ),
    Attack(
        "render --checkpoints ³,best",
        "exit codes",
        nothing,
        ["render", "{run}", "--checkpoints", "³,best", "--max-steps", "5"],
        ok=(2,),
    ),
    Attack(
        "train --seed ٣ (Arabic-Indic digit)",
        "exit codes",
        nothing,
        [*TRAIN, "--seed", "٣"],
        ok=(2,),
    ),
    # a lock whose pid is not a number names no live process: stale, taken over
    # (docs/reliability.md)
    Attack(
        ".lock with pid ²",
        "exit codes",
        lock_text("HOST ²"),
        ["resume", "{run}", "--quiet"],
        ok=(0, 2),
    ),
    Attack(
        ".lock a folder",
        "exit codes",
        lambda r, o: (r / ".lock").mkdir(),
        ["resume", "{run}", "--quiet"],
        ok=(2,),
    ),
    Attack(
        "damaged sweep manifest",
        "exit codes",
        lambda r, o: (
            (r.parent / "sw").mkdir() or (r.parent / "sw" / "manifest.json").write_text("[1, 2")
        ),
        SWEEP,
        ok=(2,),
    ),
    Attack(
        "sweep manifest of the wrong shape",
        "exit codes",
        lambda r, o: (
            (r.parent / "sw").mkdir()
            or (r.parent / "sw" / "manifest.json").write_text('{"runs": 5}')
        ),
        SWEEP,
        ok=(2,),
    ),
    Attack(
        "--name of 200 two-byte characters",
        "exit codes",
        nothing,
        [*TRAIN, "--name", "é" * 200],
        ok=(2,),
    ),
    Attack("render --fps 1e308", "exit codes", nothing, [*RENDER, "--fps", "1e308"], ok=(2,)),
    Attack("render --fps 1e-300", "exit codes", nothing, [*RENDER, "--fps", "1e-300"], ok=(2,)),
    Attack(
        "TOML seed = true",
        "exit codes",
        toml("seed = true\n"),
        ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"],
        ok=(2,),
    ),
    Attack(
        "TOML steps = 300.5",
        "exit codes",
        toml("steps = 300.5\n"),
        ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"],
        ok=(2,),
    ),
    Attack(
        "SIGTERM right after the folder appears",
        "exit codes",
        nothing,
        TRAIN,
        ok=(0, 130),
        signal_after=("folder", signal.SIGTERM),
        then=["resume", "{newest}", "--quiet"],
        check=resumable_after_sigterm,
    ),
    Attack(
        "watch with an unusable DISPLAY",
        "exit codes",
        nothing,
        ["watch", "{run}", "--episodes", "1"],
        ok=(1, 2),
        env={"DISPLAY": ":97"},
        check=non_zero_with_message,
    ),
    Attack(
        "eval with eval_results.jsonl unwritable",
        "exit codes",
        lambda r, o: (r / "eval_results.jsonl").mkdir(),
        EVAL,
        ok=(1, 2),
        check=scores_shown,
    ),
    # the Python API
    Attack(
        "api.train(seed='3')",
        "python api",
        nothing,
        api_call("api.train('Pendulum-v1', 'sac', steps=300, seed='3', runs_dir=run + '/../new')"),
        ok=(2,),
    ),
    Attack(
        "api.train(n_critics=True)",
        "python api",
        nothing,
        api_call("api.train_config('Pendulum-v1', 'redq', n_critics=True)"),
        ok=(2,),
    ),
    Attack(
        "api.train(hidden=[[1]])",
        "python api",
        nothing,
        api_call("api.train_config('Pendulum-v1', 'sac', hidden=[[1]])"),
        ok=(2,),
    ),
    Attack(
        "api.evaluate(episodes='2')",
        "python api",
        nothing,
        api_call("api.evaluate(run, episodes='2')"),
        ok=(2,),
    ),
    Attack(
        "api.evaluate(max_steps=2.5)",
        "python api",
        nothing,
        api_call("api.evaluate(run, max_steps=2.5)"),
        ok=(2,),
    ),
    Attack(
        "api.load_policy(checkpoint='²')",
        "python api",
        nothing,
        api_call("api.load_policy(run, '²')"),
        ok=(2,),
    ),
    Attack("api.load_runs(123)", "python api", nothing, api_call("api.load_runs(123)"), ok=(2,)),
    Attack(
        "api.load_curves(metric=5)",
        "python api",
        nothing,
        api_call("api.load_curves(run, metric=5)"),
        ok=(2,),
    ),
    Attack(
        "policy(NaN observation)",
        "python api",
        nothing,
        api_call(
            "a = api.load_policy(run)(np.full(3, np.nan)); assert np.isfinite(a).all(), a; "
            "print('finite')"
        ),
        ok=(2,),
    ),
    Attack(
        "policy(inf observation)",
        "python api",
        nothing,
        api_call(
            "a = api.load_policy(run)(np.array([np.inf, 0, 0])); assert np.isfinite(a).all(), a"
        ),
        ok=(2,),
    ),
    Attack(
        "load_policy on an absent CUDA device",
        "python api",
        nothing,
        api_call("api.load_policy(run, device='cuda')"),
        ok=(2,),
        check=lambda r, o, res: (
            []
            if "CUDA" in res[0]["text"]
            and "unreadable" not in res[0]["text"]
            and "no readable" not in res[0]["text"]
            else ["does not say that CUDA is absent"]
        ),
    ),
]


__all__ = ["ATTACKS", "Attack", "write_template_config"]
