"""Every path inside a run folder, and the rules that keep it there.

A run folder is a sandbox: it may come from a labmate, a cluster or a
download, so nothing read from its own files may lead outside it. This module
is the one place that turns a name into a path inside a run:

- fixed names of ours (`config.json`, `checkpoints/`, ...) are joined to the
  run folder and resolved; a path that resolves outside the run (a symlink
  to elsewhere) is refused;
- names that come from the run's files (the `latest`/`best` pointers, the
  replay-buffer segments listed in `meta.json`) must be one path component
  matching the pattern the store writes, before they are joined;
- nothing inside `checkpoints/` is followed through a symlink, even one that
  stays inside the run: the store only ever writes plain files and folders
  there, so a link is damage (or an attack) and is treated as such.

Every file the tool opens inside a run or sweep folder goes through `open_inside`
(or `RunPaths.open`): the containment rule above, then `open_regular`, which
opens without blocking and refuses anything but a regular file (a FIFO would
block forever, a device never end). Outputs are created with `create_new`
(exclusive: two commands never write the same name).

Deleting is the store's business; it only deletes names that `is_checkpoint_name`,
`is_segment_name` or `is_temporary_name` accept, found with `entries` (which
never follows links).
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import stat
from pathlib import Path
from typing import IO

from redq_cli.errors import NotRegularFile, UnsafePath

CHECKPOINT_RE = re.compile(r"step-(\d{10})")
SEGMENT_RE = re.compile(r"seg-(\d{12})-(\d{12})-[0-9a-f]{6}\.npz")
TEMPORARY_RE = re.compile(r"\.tmp-[A-Za-z0-9.-]+")
POINTERS = ("latest", "best")

# A user-chosen folder name (`--name` of train and sweep): one component, not hidden, no control
# characters.
FOLDER_NAME_RE = re.compile(r"[^/\\\x00-\x1f.][^/\\\x00-\x1f]{0,199}")


# File systems limit one name to 255 bytes; a run folder's own names (checkpoints-..., corrupt-...,
# status.json.damaged-...) stay short, but `<name>-<k>` and .discarded/<name>-<date> add up to 24
# bytes.
MAX_NAME_BYTES = 255 - 24


def folder_name_problem(name: str) -> str | None:
    """Why `name` cannot be a run or sweep folder name, or None when it can.

    One path component only: no '/' or '\\', not starting with '.' (so
    neither '..' nor a hidden folder), no control characters, 1 to 200 characters and at most
    MAX_NAME_BYTES bytes in the file system's encoding (é is two).
    """
    if FOLDER_NAME_RE.fullmatch(name) and len(os.fsencode(name)) <= MAX_NAME_BYTES:
        return None
    return (
        f"must be a single folder name (no '/', not starting with '.', at most 200 characters and "
        f"{MAX_NAME_BYTES} bytes), got {name!r}"
    )


def checkpoint_name(step: int) -> str:
    return f"step-{step:010d}"


def is_checkpoint_name(name: str) -> bool:
    return CHECKPOINT_RE.fullmatch(name) is not None


def checkpoint_step(name: str) -> int:
    match = CHECKPOINT_RE.fullmatch(name)
    if match is None:
        raise UnsafePath(f"{name!r} is not a checkpoint name (step-<10 digits>)")
    return int(match.group(1))


def is_segment_name(name: str) -> bool:
    return SEGMENT_RE.fullmatch(name) is not None


def segment_range(name: str) -> tuple[int, int]:
    """Transitions [start, stop) held by a segment, from its name."""
    match = SEGMENT_RE.fullmatch(name)
    if match is None:
        raise UnsafePath(
            f"{name!r} is not a replay-buffer segment name (seg-<12 digits>-<12 digits>-<hex>.npz)"
        )
    return int(match.group(1)), int(match.group(2))


def is_temporary_name(name: str) -> bool:
    return TEMPORARY_RE.fullmatch(name) is not None


_MODES = {
    "rb": os.O_RDONLY,
    "ab": os.O_RDWR | os.O_APPEND | os.O_CREAT,  # read too: the last byte is checked
    "xb": os.O_WRONLY | os.O_CREAT | os.O_EXCL,
    "r+b": os.O_RDWR,
}


def open_regular(path: Path, mode: str = "rb", follow: bool = True) -> IO[bytes]:
    """`path` opened in binary `mode` ("rb", "ab": append, "xb": exclusive create, "r+b") if it is a
    regular file.

    The open itself never blocks (O_NONBLOCK, cleared once the file is known to be regular), so a
    FIFO or a device is refused with NotRegularFile instead of hanging; `follow=False` refuses a
    symbolic link as the last component (O_NOFOLLOW).
    """
    flags = _MODES[mode] | os.O_NONBLOCK | os.O_CLOEXEC | (0 if follow else os.O_NOFOLLOW)
    try:
        fd = os.open(path, flags, 0o666)
    except IsADirectoryError:
        raise NotRegularFile(f"{path} is not a regular file") from None
    except OSError as exc:
        if exc.errno == errno.ENXIO:  # a FIFO opened for writing with no reader
            raise NotRegularFile(f"{path} is not a regular file") from None
        if exc.errno == errno.ELOOP and not follow:
            raise UnsafePath(f"{path} is a symbolic link; refusing to follow it") from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise NotRegularFile(f"{path} is not a regular file")
    fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
    return os.fdopen(fd, mode.replace("x", "w"))


def check_regular_file(path: Path) -> Path:
    """`path` when it is absent or a regular file, else NotRegularFile (never opens it, so never
    blocks)."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        return Path(path)
    if not stat.S_ISREG(info.st_mode):
        raise NotRegularFile(f"{path} is not a regular file")
    return Path(path)


def open_inside(root: Path, relpath: str | Path, mode: str = "rb") -> IO:
    """root/relpath opened with `open_regular`, after the containment rule (`RunPaths(root).file`).

    The one way to open a file inside a run or sweep folder that a folder from elsewhere may hold:
    a link that leads outside `root` is UnsafePath, a FIFO or device NotRegularFile, both exit 2.
    """
    return open_regular(RunPaths(root).file(*Path(relpath).parts), mode)


def create_new(path: Path) -> bool:
    """Claim `path` by creating it empty, exclusively (never through a link): True when it is now
    ours.

    Used as `numbered_path(..., claim=create_new)`: two commands writing outputs of the same name at
    once get two names; the claimed empty file is then replaced by the finished one.
    """
    try:
        fd = os.open(
            path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666
        )
    except FileExistsError:
        return False
    os.close(fd)
    return True


class RunPaths:
    """Paths of one run folder; every accessor checks containment before returning."""

    def __init__(self, run_dir: Path) -> None:
        self.root = Path(run_dir)

    # ------------------------------------------------------------ containment
    def inside(self, path: Path) -> Path:
        """`path` itself, after checking that it resolves to a place inside the run folder."""
        real_root = self.root.resolve()
        real = Path(path).resolve()
        if real != real_root and not real.is_relative_to(real_root):
            raise UnsafePath(
                f"{path} leads outside the run folder {self.root} (to {real}); refusing to follow "
                "it"
            )
        return Path(path)

    def file(self, *parts: str) -> Path:
        """A fixed name of ours (config.json, episodes.csv, videos, ...) inside the run."""
        return self.inside(self.root.joinpath(*parts))

    def open(self, relpath: str | Path, mode: str = "rb") -> IO:
        """A fixed file of ours opened inside the run (`open_inside`)."""
        return open_inside(self.root, relpath, mode)

    def folder(self, *parts: str) -> Path:
        """A folder of ours (videos/, frames/, tensorboard/, logs/, .discarded/) inside the run or
        sweep folder, created if missing; a link leading outside, or a file in its place, is
        refused."""
        path = self.file(*parts)
        try:
            path.mkdir(parents=True, exist_ok=True)
        # a file, FIFO or device in its place (or a parent's)
        except (FileExistsError, NotADirectoryError):
            pass
        if not self.inside(path).is_dir():
            raise NotRegularFile(f"{path} is not a folder")
        return path

    @staticmethod
    def not_a_link(path: Path) -> Path:
        if path.is_symlink():
            raise UnsafePath(
                f"{path} is a symbolic link; the checkpoint store never makes one, so it is not "
                "followed"
            )
        return path

    # ------------------------------------------------------------ fixed files
    @property
    def config(self) -> Path:
        return self.file("config.json")

    @property
    def status(self) -> Path:
        return self.file("status.json")

    @property
    def lock(self) -> Path:
        return self.file(".lock")

    @property
    def episodes_csv(self) -> Path:
        return self.file("episodes.csv")

    @property
    def evals_csv(self) -> Path:
        return self.file("evals.csv")

    @property
    def eval_results(self) -> Path:
        return self.file("eval_results.jsonl")

    @property
    def videos(self) -> Path:
        return self.file("videos")

    @property
    def frames(self) -> Path:
        return self.file("frames")

    # ------------------------------------------------------------ checkpoints/
    @property
    def checkpoints(self) -> Path:
        return self.not_a_link(self.file("checkpoints"))

    @property
    def buffer(self) -> Path:
        return self.inside(self.not_a_link(self.checkpoints / "buffer"))

    def checkpoint(self, name: str) -> Path:
        """checkpoints/<name> for a name of the store's pattern (it may come from a pointer
        file)."""
        if not is_checkpoint_name(name):
            raise UnsafePath(f"{name!r} is not a checkpoint name (step-<10 digits>)")
        return self.inside(self.not_a_link(self.checkpoints / name))

    def checkpoint_file(self, checkpoint_dir: Path, name: str) -> Path:
        """A file of one checkpoint (meta.json, state.pt, episode.npz): never through a link."""
        self.not_a_link(checkpoint_dir)
        return self.inside(self.not_a_link(checkpoint_dir / name))

    def pointer(self, which: str) -> Path:
        if which not in POINTERS:
            raise UnsafePath(f"{which!r} is not a checkpoint pointer")
        return self.inside(self.not_a_link(self.checkpoints / which))

    def segment(self, name: str) -> Path:
        """checkpoints/buffer/<name> for a name of the store's segment pattern (names come from
        meta.json)."""
        segment_range(name)
        return self.inside(self.not_a_link(self.buffer / name))

    def complete_checkpoints(self) -> list[Path]:
        """Complete checkpoints (real folders of the store's naming with a plain meta.json), oldest
        first."""
        found = [
            p
            for p in self.entries(self.checkpoints)
            if is_checkpoint_name(p.name)
            and not p.is_symlink()
            and p.is_dir()
            and (p / "meta.json").is_file()
            and not (p / "meta.json").is_symlink()
        ]
        return sorted(found, key=lambda p: checkpoint_step(p.name))

    def entries(self, folder: Path) -> list[Path]:
        """Entries of a folder inside the run, links included but never followed (for rotation)."""
        folder = self.inside(self.not_a_link(folder))
        if not folder.is_dir():
            return []
        return sorted(folder.iterdir())
