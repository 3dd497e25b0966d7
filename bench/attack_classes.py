"""The second pass's attack classes (issue 25), run by bench/attacks.py beside the first pass's.

Each `Attack` damages a fresh copy of the small run (or builds what it needs beside it), runs one or
more commands, and adds its own check to the common ones (exit code, no traceback, no hang, the
`outside/` folder untouched). `ok` is the set of exit codes that keep the promise for that attack
(a full disk is a run-time failure: exit 1 with a message, never 0).
"""

from __future__ import annotations

import json
import os
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from hostile import edit_json, latest_checkpoint


@dataclass
class Attack:
    name: str
    klass: str
    setup: Callable[[Path, Path], None]
    command: list[str]  # `redq` arguments, or ["python", CODE] for the Python API
    ok: tuple[int, ...] = (0, 2)
    check: Optional[Callable[[Path, Path, list], list[str]]] = None  # (run, outside, results) -> problems
    copies: int = 1  # that many copies of the command at once
    limits: dict = field(default_factory=dict)  # resource limits of the process (RLIMIT_FSIZE, RLIMIT_AS)
    signal_after: Optional[tuple[str, int]] = None  # ("start", SIGINT): at start-up; ("folder", SIGTERM)
    env: dict = field(default_factory=dict)
    then: Optional[list[str]] = None  # a follow-up command whose result counts too (e.g. resume)


def fifo(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


def relink(path: Path, target: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        import shutil

        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    path.symlink_to(target, target_is_directory=target.is_dir())


def nothing(run: Path, outside: Path) -> None:
    pass


def files_in(folder: Path, suffix: str) -> list[Path]:
    return sorted(p for p in folder.glob(f"*{suffix}") if not p.name.startswith(".")) if folder.is_dir() else []


# ---------------------------------------------------------------------------- checks

def playable_or_absent(sub: str, suffix: str):
    """Every output under run/<sub> decodes completely; after a failure nothing (no partial) is there."""
    def check(run: Path, outside: Path, results: list) -> list[str]:
        problems = []
        folder = run / sub
        outputs = files_in(folder, suffix)
        leftovers = [p.name for p in folder.iterdir() if p.name.startswith(".")] if folder.is_dir() else []
        if leftovers:
            problems.append(f"temporary files left: {leftovers}")
        if any(r["exit"] == 0 for r in results) and not outputs:
            problems.append("exit 0 but no output")
        for out in outputs:
            if not readable_output(out):
                problems.append(f"{out.name} announced but cannot be read")
        return problems
    return check


def readable_output(path: Path) -> bool:
    try:
        if path.suffix == ".png":
            from PIL import Image

            with Image.open(path) as im:
                im.load()
            return True
        import imageio.v2 as iio

        reader = iio.get_reader(path, format="FFMPEG")
        frames = sum(1 for _ in reader)
        reader.close()
        return frames > 0
    except Exception:  # noqa: BLE001 - any failure to decode is the finding
        return False


def distinct_outputs(sub: str, suffix: str, expected: int):
    def check(run: Path, outside: Path, results: list) -> list[str]:
        outputs = files_in(run / sub, suffix)
        problems = playable_or_absent(sub, suffix)(run, outside, results)
        if len(outputs) != expected:
            problems.append(f"{len(outputs)} files for {expected} commands")
        return problems
    return check


def eval_lines(expected_new: int):
    def check(run: Path, outside: Path, results: list) -> list[str]:
        lines = (run / "eval_results.jsonl").read_text().splitlines() if (run / "eval_results.jsonl").is_file() else []
        if len(lines) != expected_new:
            return [f"{len(lines)} lines in eval_results.jsonl after {expected_new} evals"]
        return []
    return check


def config_unchanged(run: Path, outside: Path, results: list) -> list[str]:
    original = (run.parent.parent / "template-config.json").read_text()
    return [] if (run / "config.json").read_text() == original else ["config.json changed by a refused command"]


def nothing_renamed(run: Path, outside: Path, results: list) -> list[str]:
    corrupt = [p.name for p in (run / "checkpoints").glob("corrupt-*")]
    problems = [f"renamed {corrupt}"] if corrupt else []
    said = " ".join(r["text"] for r in results)
    if "version 2" not in said and "format_version 2" not in said and "format 2" not in said:
        problems.append("the message does not name the newer version")
    return problems


def scores_shown(run: Path, outside: Path, results: list) -> list[str]:
    r = results[0]
    problems = [] if "return mean" in r["text"] else ["the scores were not printed"]
    if r["exit"] == 0:
        problems.append("exit 0 although the result was not recorded")
    return problems


def one_sweep_folder_per_run(run: Path, outside: Path, results: list) -> list[str]:
    sweep = run.parent / "sw"
    folders = sorted(p.name for p in sweep.iterdir() if p.is_dir() and (p / "config.json").exists())
    return [] if len(folders) == 1 else [f"run folders {folders} for one run"]


def resumable_after_sigterm(run: Path, outside: Path, results: list) -> list[str]:
    follow = results[-1]
    return [] if follow["exit"] == 0 else [f"the folder left by SIGTERM cannot be resumed (exit {follow['exit']})"]


def non_zero_with_message(run: Path, outside: Path, results: list) -> list[str]:
    r = results[0]
    return [] if r["exit"] != 0 and "error:" in r["text"] else ["exit 0 without opening a window"]


# ---------------------------------------------------------------------------- setups

def make_sweep_folder(run: Path, outside: Path, link_logs: str = "") -> None:
    sweep = run.parent / "sw"
    (sweep).mkdir()
    if link_logs == "folder":
        (sweep / "logs").symlink_to(outside)
    elif link_logs == "file":
        (sweep / "logs").mkdir()
        (sweep / "logs" / "SAC_alphaauto-Pendulum-s3.log").symlink_to(outside / "notes.txt")


def checkpointless_run_in_sweep(run: Path, outside: Path) -> None:
    """A sweep's run folder with no checkpoint (set aside to .discarded/), and .discarded linked outside."""
    import shutil

    sweep = run.parent / "sw"
    sweep.mkdir()
    target = sweep / "SAC_alphaauto-Pendulum-s3"
    shutil.copytree(run, target)
    shutil.rmtree(target / "checkpoints")
    (target / "checkpoints").mkdir()
    (sweep / ".discarded").symlink_to(outside)


def newer_format(run: Path, outside: Path) -> None:
    for ckpt in (run / "checkpoints").glob("step-*"):
        edit_json(ckpt / "meta.json", format_version=2)


def toml(text: str):
    def setup(run: Path, outside: Path) -> None:
        (run.parent / "opts.toml").write_text(text)
    return setup


def lock_text(text: str):
    def setup(run: Path, outside: Path) -> None:
        import socket

        (run / ".lock").write_text(text.replace("HOST", socket.gethostname()))
    return setup


SWEEP = ["sweep", "--algo", "sac", "--env", "Pendulum-v1", "--seeds", "3", "--steps", "300", "--start-steps", "256",
         "--batch-size", "64", "--hidden", "32,32", "--save-every", "100", "--eval-every", "0", "--name", "sw",
         "--runs-dir", "{runs}", "--workers", "1"]
EVAL = ["eval", "{run}", "--episodes", "1", "--max-steps", "5"]
RENDER = ["render", "{run}", "--max-steps", "20"]
TRAIN = ["train", "Pendulum-v1", "--algo", "sac", "--steps", "300", "--start-steps", "256", "--batch-size", "64",
         "--hidden", "32,32", "--runs-dir", "{runs}/new", "--quiet"]
FULL_DISK = {"RLIMIT_FSIZE": 8192}  # every file the process (and ffmpeg) writes stops at 8 KiB, as on a full disk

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
    # (a video that fits in the limit is a success; the check is that no unreadable file is announced)
    Attack("render mp4 on a full disk", "result reported", nothing, ["render", "{run}", "--max-steps", "200"],
           ok=(0, 1), check=playable_or_absent("videos", ".mp4"), limits=FULL_DISK),
    Attack("render --frames on a full disk", "result reported", nothing,
           ["render", "{run}", "--frames", "--max-steps", "20"], ok=(1,), check=playable_or_absent("frames", ".png"),
           limits=FULL_DISK),
    Attack("render --checkpoints reel on a full disk", "result reported", nothing,
           ["render", "{run}", "--checkpoints", "100,300", "--max-steps", "20"], ok=(0, 1),
           check=playable_or_absent("videos", ".mp4"), limits=FULL_DISK),
    Attack("resume --video-every on a full disk", "result reported", nothing,
           ["resume", "{run}", "--steps", "400", "--video-every", "400", "--quiet"], ok=(0, 1),
           check=playable_or_absent("videos", ".mp4"), limits={"RLIMIT_FSIZE": 2**20}),
    # concurrent writers lose work
    Attack("four evals at once", "concurrency", nothing, EVAL, copies=4, check=eval_lines(4)),
    # the same race made likely: each of four processes records ten results as fast as it can
    Attack("four processes recording ten evals each", "concurrency", nothing,
           api_call("for _ in range(10): api.evaluate(run, episodes=1, max_steps=1, record=True)"), copies=4,
           check=eval_lines(40)),
    Attack("two renders at once", "concurrency", nothing, RENDER, copies=2, check=distinct_outputs("videos", ".mp4", 2)),
    Attack("two strips at once", "concurrency", nothing, ["render", "{run}", "--frames", "--max-steps", "20"],
           copies=2, check=distinct_outputs("frames", ".png", 2)),
    Attack("two identical sweeps at once", "concurrency", nothing, SWEEP, copies=2, ok=(0, 2),
           check=one_sweep_folder_per_run),
    # a refused command still changes the run
    Attack("resume --device cuda:7 (absent)", "check then change", nothing,
           ["resume", "{run}", "--device", "cuda:7", "--steps", "900"], check=config_unchanged),
    Attack("resume --threads 10^9", "check then change", nothing,
           ["resume", "{run}", "--threads", "1000000000", "--steps", "900"], check=config_unchanged),
    Attack("resume of a newer checkpoint format", "check then change", newer_format, ["resume", "{run}", "--quiet"],
           ok=(2,), check=nothing_renamed),
    Attack("eval of a newer checkpoint format", "check then change", newer_format, EVAL, ok=(2,),
           check=nothing_renamed),
    Attack("api.train(steps=300.5)", "check then change", nothing,
           api_call("api.train('Pendulum-v1', 'sac', steps=300.5, runs_dir=run + '/../new'); print('trained')"),
           ok=(2,)),
    # containment beyond checkpoints/
    Attack("videos/ -> outside (resume --video-every)", "containment", lambda r, o: relink(r / "videos", o),
           ["resume", "{run}", "--steps", "400", "--video-every", "400", "--quiet"]),
    Attack("tensorboard/ -> outside (resume --tensorboard)", "containment",
           lambda r, o: relink(r / "tensorboard", o), ["resume", "{run}", "--steps", "400", "--tensorboard", "--quiet"]),
    Attack("sweep logs/ -> outside", "containment", lambda r, o: make_sweep_folder(r, o, "folder"), SWEEP),
    Attack("sweep log file -> outside file", "containment", lambda r, o: make_sweep_folder(r, o, "file"), SWEEP),
    Attack("sweep .discarded -> outside", "containment", checkpointless_run_in_sweep, SWEEP),
    Attack("eval_results.jsonl a FIFO", "containment", lambda r, o: fifo(r / "eval_results.jsonl"), EVAL),
    Attack("evals.csv a FIFO (resume)", "containment", lambda r, o: fifo(r / "evals.csv"),
           ["resume", "{run}", "--steps", "400", "--quiet"]),
    Attack("a video name taken by a link outside", "containment",
           lambda r, o: (r / "videos").mkdir(exist_ok=True) or (
               r / "videos" / "SAC_alphaauto-Pendulum-step300-ep0.mp4").symlink_to(o / "notes.txt"), RENDER),
    # hangs and tracebacks
    Attack("--config nested 100000 deep", "hangs and tracebacks", toml("x = " + "[" * 100_000),
           ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"], ok=(2,)),
    Attack("--config with a 5000-digit integer", "hangs and tracebacks", toml("steps = " + "9" * 5000),
           ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"], ok=(2,)),
    Attack("--config /dev/zero (endless)", "hangs and tracebacks", nothing,
           ["train", "Pendulum-v1", "--config", "/dev/zero", "--print-config"], ok=(2,),
           limits={"RLIMIT_AS": 3 * 2**30}),
    Attack("--config a FIFO", "hangs and tracebacks", lambda r, o: os.mkfifo(r.parent / "opts.toml"),
           ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"], ok=(2,)),
    Attack("Ctrl-C during start-up", "hangs and tracebacks", nothing, ["ls", "{runs}"], ok=(130,),
           signal_after=("start", signal.SIGINT)),
    Attack("train --threads 10^9", "hangs and tracebacks", nothing, [*TRAIN, "--threads", "1000000000"], ok=(2,)),
    # exit codes and messages
    Attack("eval --checkpoint ² (not ASCII)", "exit codes", nothing, [*EVAL, "--checkpoint", "²"], ok=(2,)),
    Attack("render --checkpoints ³,best", "exit codes", nothing,
           ["render", "{run}", "--checkpoints", "³,best", "--max-steps", "5"], ok=(2,)),
    Attack("train --seed ٣ (Arabic-Indic digit)", "exit codes", nothing, [*TRAIN, "--seed", "٣"], ok=(2,)),
    Attack(".lock with pid ²", "exit codes", lock_text("HOST ²"), ["resume", "{run}", "--quiet"], ok=(2,)),
    Attack(".lock a folder", "exit codes", lambda r, o: (r / ".lock").mkdir(), ["resume", "{run}", "--quiet"],
           ok=(2,)),
    Attack("damaged sweep manifest", "exit codes",
           lambda r, o: (r.parent / "sw").mkdir() or (r.parent / "sw" / "manifest.json").write_text("[1, 2"),
           SWEEP, ok=(2,)),
    Attack("sweep manifest of the wrong shape", "exit codes",
           lambda r, o: (r.parent / "sw").mkdir() or (r.parent / "sw" / "manifest.json").write_text('{"runs": 5}'),
           SWEEP, ok=(2,)),
    Attack("--name of 200 two-byte characters", "exit codes", nothing, [*TRAIN, "--name", "é" * 200], ok=(2,)),
    Attack("render --fps 1e308", "exit codes", nothing, [*RENDER, "--fps", "1e308"], ok=(2,)),
    Attack("render --fps 1e-300", "exit codes", nothing, [*RENDER, "--fps", "1e-300"], ok=(2,)),
    Attack("TOML seed = true", "exit codes", toml("seed = true\n"),
           ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"], ok=(2,)),
    Attack("TOML steps = 300.5", "exit codes", toml("steps = 300.5\n"),
           ["train", "Pendulum-v1", "--config", "{runs}/opts.toml", "--print-config"], ok=(2,)),
    Attack("SIGTERM right after the folder appears", "exit codes", nothing, TRAIN, ok=(0, 130),
           signal_after=("folder", signal.SIGTERM), then=["resume", "{newest}", "--quiet"],
           check=resumable_after_sigterm),
    Attack("watch with an unusable DISPLAY", "exit codes", nothing, ["watch", "{run}", "--episodes", "1"],
           ok=(1, 2), env={"DISPLAY": ":97"}, check=non_zero_with_message),
    Attack("eval with eval_results.jsonl unwritable", "exit codes", lambda r, o: (r / "eval_results.jsonl").mkdir(),
           EVAL, ok=(1, 2), check=scores_shown),
    # the Python API
    Attack("api.train(seed='3')", "python api", nothing,
           api_call("api.train('Pendulum-v1', 'sac', steps=300, seed='3', runs_dir=run + '/../new')"), ok=(2,)),
    Attack("api.train(n_critics=True)", "python api", nothing,
           api_call("api.train_config('Pendulum-v1', 'redq', n_critics=True)"), ok=(2,)),
    Attack("api.train(hidden=[[1]])", "python api", nothing,
           api_call("api.train_config('Pendulum-v1', 'sac', hidden=[[1]])"), ok=(2,)),
    Attack("api.evaluate(episodes='2')", "python api", nothing, api_call("api.evaluate(run, episodes='2')"), ok=(2,)),
    Attack("api.evaluate(max_steps=2.5)", "python api", nothing, api_call("api.evaluate(run, max_steps=2.5)"),
           ok=(2,)),
    Attack("api.load_policy(checkpoint='²')", "python api", nothing, api_call("api.load_policy(run, '²')"), ok=(2,)),
    Attack("api.load_runs(123)", "python api", nothing, api_call("api.load_runs(123)"), ok=(2,)),
    Attack("api.load_curves(metric=5)", "python api", nothing, api_call("api.load_curves(run, metric=5)"), ok=(2,)),
    Attack("policy(NaN observation)", "python api", nothing,
           api_call("a = api.load_policy(run)(np.full(3, np.nan)); assert np.isfinite(a).all(), a; print('finite')"),
           ok=(2,)),
    Attack("policy(inf observation)", "python api", nothing,
           api_call("a = api.load_policy(run)(np.array([np.inf, 0, 0])); assert np.isfinite(a).all(), a"), ok=(2,)),
    Attack("load_policy on an absent CUDA device", "python api", nothing,
           api_call("api.load_policy(run, device='cuda')"), ok=(2,),
           check=lambda r, o, res: [] if "CUDA" in res[0]["text"] and "unreadable" not in res[0]["text"]
           and "no readable" not in res[0]["text"] else ["does not say that CUDA is absent"]),
]


def write_template_config(run: Path) -> None:
    """The run's config.json before the attack, for `config_unchanged`."""
    (run.parent.parent / "template-config.json").write_text((run / "config.json").read_text())


__all__ = ["ATTACKS", "Attack", "json", "latest_checkpoint", "write_template_config"]
