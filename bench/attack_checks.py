"""What the second pass's attacks (bench/attack_classes.py) set up in a run folder and check
afterwards.

A setup is `function(run, outside)`; a check is `function(run, outside, results) -> problems`, added
to the common checks of bench/attacks.py (exit code, no traceback, no hang, `outside/` untouched).
"""

from __future__ import annotations

import os
from pathlib import Path

from testkit.hostile import edit_json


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
    return (
        sorted(p for p in folder.glob(f"*{suffix}") if not p.name.startswith("."))
        if folder.is_dir()
        else []
    )


# ---------------------------------------------------------------------------- checks


def playable_or_absent(sub: str, suffix: str):
    """Every output under run/<sub> decodes completely; after a failure nothing (no partial) is
    there."""

    def check(run: Path, outside: Path, results: list) -> list[str]:
        problems = []
        folder = run / sub
        outputs = files_in(folder, suffix)
        leftovers = (
            [p.name for p in folder.iterdir() if p.name.startswith(".")] if folder.is_dir() else []
        )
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
        lines = (
            (run / "eval_results.jsonl").read_text().splitlines()
            if (run / "eval_results.jsonl").is_file()
            else []
        )
        if len(lines) != expected_new:
            return [f"{len(lines)} lines in eval_results.jsonl after {expected_new} evals"]
        return []

    return check


def config_unchanged(run: Path, outside: Path, results: list) -> list[str]:
    original = (run.parent.parent / "template-config.json").read_text()
    return (
        []
        if (run / "config.json").read_text() == original
        else ["config.json changed by a refused command"]
    )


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
    return (
        []
        if follow["exit"] == 0
        else [f"the folder left by SIGTERM cannot be resumed (exit {follow['exit']})"]
    )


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
    """A sweep's run folder with no checkpoint (set aside to .discarded/), and .discarded linked
    outside."""
    import shutil

    sweep = run.parent / "sw"
    sweep.mkdir()
    target = sweep / "SAC_alphaauto-Pendulum-s3"
    shutil.copytree(run, target)
    shutil.rmtree(target / "checkpoints")
    (target / "checkpoints").mkdir()
    # not finished (a finished run is skipped): stopped before its first checkpoint, so the sweep
    # sets it aside
    edit_json(target / "status.json", state="interrupted", step=0)
    (sweep / ".discarded").symlink_to(outside)


def sweep_run_tensorboard_linked(run: Path, outside: Path) -> None:
    """The run as a sweep's (finished at 300 steps, so a sweep to 400 resumes it), its tensorboard/
    linked outside."""
    import shutil

    target = run.parent / "sw" / "SAC_alphaauto-Pendulum-s3"
    shutil.copytree(run, target, symlinks=True)
    relink(target / "tensorboard", outside)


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


def write_template_config(run: Path) -> None:
    """The run's config.json before the attack, for `config_unchanged`."""
    (run.parent.parent / "template-config.json").write_text((run / "config.json").read_text())
