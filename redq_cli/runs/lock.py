"""The training lock: one process trains a run folder at a time.

The lock file `<run>/.lock` holds "<host> <pid>" of that process; it is
written and read only here. A lock whose process is gone (killed, machine
restarted) is stale: the next training process takes it over, and `redq ls`
shows the run as interrupted rather than running. A lock held on another
host is trusted, since its process cannot be checked from here.
"""

from __future__ import annotations

import fcntl
import os
import socket
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Optional

from redq_cli.checks import is_step_text
from redq_cli.errors import RunError
from redq_cli.runs.paths import RunPaths, check_regular_file
from redq_cli.runs.reading import regular_file


@contextmanager
def run_lock(run_dir: Path, warn=print, doing: str = "trained"):
    """One training process per run folder (or sweep process per sweep folder: `doing`="run as a
    sweep"); a lock left by a dead process is taken over."""
    lock = RunPaths(run_dir).lock
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY | os.O_NOFOLLOW)
            with os.fdopen(fd, "w") as fh:
                fh.write(f"{socket.gethostname()} {os.getpid()}")
            break
        except FileExistsError:
            # a folder or FIFO named .lock: refused (exit 2), never removed
            check_regular_file(lock)
            holder = lock_holder(run_dir)
            if holder is None:
                warn(f"warning: taking over the stale lock {lock} (its process is gone)")
                lock.unlink(missing_ok=True)
                continue
            host, pid = holder
            raise RunError(f"{run_dir} is being {doing} by process {pid} on {host} (lock {lock})")
    else:
        raise RunError(f"could not lock {run_dir}")
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


@contextmanager
def folders_locked(*folders: Path):
    """Hold an exclusive lock on each folder (flock on the folder itself, so nothing is written
    into it) while the block runs; another process waits its turn, and a killed holder's lock goes
    with it. The same folder named twice is locked once (a second flock from this process would
    wait forever)."""
    unique = sorted({os.path.realpath(f) for f in folders})
    with ExitStack() as stack:
        for folder in unique:
            fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
            stack.callback(os.close, fd)
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield


def lock_holder(run_dir: Path) -> Optional[tuple[str, str]]:
    """(host, pid) of the live process that holds the run's lock, else None (no lock, or a dead
    process's)."""
    try:
        host, _, pid = (
            regular_file(RunPaths(run_dir).lock, limit=4096).read_text().strip().partition(" ")
        )
    except (OSError, UnicodeDecodeError, RunError):
        return None
    if host != socket.gethostname():
        return host, pid  # held on another machine: trust it
    # damaged (not a pid of ours): no live process holds it
    if not is_step_text(pid) or int(pid) > 2**31:
        return None
    return (host, pid) if _alive(int(pid)) else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
