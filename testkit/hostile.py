"""Helpers for the hardening tests: a small real run to damage and a sibling folder to watch."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

from testkit.cli_runner import TINY, copy_run, redq

# A 300-step SAC run on Pendulum: checkpoints at 100, 200 and 300, and at 150 where its first eval
# was the best so far (evals at 150 and 300; updates start at 256; one 200-step episode finished).
RUN_ARGS = [
    "train",
    "Pendulum-v1",
    "--algo",
    "sac",
    "--steps",
    "300",
    "--save-every",
    "100",
    "--keep",
    "5",
    "--eval-every",
    "150",
    "--eval-episodes",
    "1",
    "--seed",
    "3",
    "--name",
    "run",
    *TINY,
]


def make_small_run(base: Path) -> Path:
    redq(*RUN_ARGS, "--runs-dir", base, check=True)
    return base / "run"


def lab(template: Path, where: Path) -> tuple[Path, Path]:
    """A fresh copy of the template run and, beside it, an `outside/` folder an attack would aim
    at."""
    run = copy_run(template, where)
    outside = where / "outside"
    (outside / "ckpt" / "step-0000000100").mkdir(parents=True)
    latest = template / "checkpoints" / "step-0000000300"
    for name in ("meta.json", "state.pt", "episode.npz"):  # a complete foreign checkpoint
        shutil.copy(latest / name, outside / "ckpt" / "step-0000000100" / name)
    segment = sorted((template / "checkpoints" / "buffer").iterdir())[0]
    shutil.copy(
        segment, outside / segment.name
    )  # a foreign replay-buffer segment with a valid name
    (outside / "notes.txt").write_text("a file of the user's that must stay as it is\n")
    return run, outside


def snapshot(folder: Path) -> dict[str, str]:
    """Every entry below `folder` (links not followed) with its content hash: equal snapshots =
    untouched."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            rel = str(path.relative_to(folder))
            if path.is_symlink():
                out[rel] = "link:" + os.readlink(path)
            elif path.is_file():
                out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
            else:
                out[rel] = "dir"
    return out


_WATCHED: list[tuple[str, list[str]]] = []  # (folder, touches) while a `watching` block is open
_PATH_EVENTS = {
    "open",
    "os.listdir",
    "os.scandir",
    "os.remove",
    "os.rename",
    "os.rmdir",
    "os.mkdir",
    "os.symlink",
    "os.link",
    "shutil.rmtree",
    "shutil.copyfile",
    "os.chmod",
    "os.truncate",
}


def _audit(event: str, args: tuple) -> None:
    if not _WATCHED or event not in _PATH_EVENTS or not args:
        return
    # An open with O_NOFOLLOW (open_regular(follow=False)) does not follow a link in the last
    # component: only the folders above it are resolved, or refusing a link would count as reaching
    # its target.
    nofollow = (
        event == "open"
        and len(args) > 2
        and isinstance(args[2], int)
        and bool(args[2] & os.O_NOFOLLOW)
    )
    for arg in args[:2]:
        if isinstance(arg, (str, bytes, os.PathLike)):
            try:
                name = os.fsdecode(arg)
                path = (
                    os.path.join(os.path.realpath(os.path.dirname(name)), os.path.basename(name))
                    if nofollow
                    else os.path.realpath(name)
                )
            except (TypeError, ValueError):
                continue
            for folder, touches in _WATCHED:
                if path == folder or path.startswith(folder + os.sep):
                    touches.append(f"{event} {path}")


sys.addaudithook(_audit)  # audit hooks cannot be removed; this one is idle outside `watching`


@contextlib.contextmanager
def watching(folder: Path):
    """Record every open, listing, rename or delete this process makes inside `folder` (Python audit
    events)."""
    touches: list[str] = []
    entry = (os.path.realpath(folder), touches)
    _WATCHED.append(entry)
    try:
        yield touches
    finally:
        _WATCHED.remove(entry)


def edit_json(path: Path, **changes) -> None:
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def latest_checkpoint(run: Path) -> Path:
    return run / "checkpoints" / (run / "checkpoints" / "latest").read_text().strip()


def poison_policy(run: Path) -> Path:
    """The latest checkpoint's policy weights all NaN, its checksum made to match: a diverged run,
    not a damaged checkpoint (which would be skipped for the one before)."""
    import torch

    checkpoint = latest_checkpoint(run)
    state = torch.load(checkpoint / "state.pt", weights_only=True)
    for tensor in state["agent"]["policy"].values():
        if tensor.is_floating_point():
            tensor.fill_(float("nan"))
    torch.save(state, checkpoint / "state.pt")
    meta = json.loads((checkpoint / "meta.json").read_text())
    meta["sha256"]["state.pt"] = hashlib.sha256((checkpoint / "state.pt").read_bytes()).hexdigest()
    (checkpoint / "meta.json").write_text(json.dumps(meta))
    return checkpoint
