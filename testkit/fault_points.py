"""Kills and races at exact points, for the records tests and bench/attack_third_records.py.

A child `redq` process runs with a Python audit hook (sys.addaudithook) that acts at one named
event, so a test of an interrupted or concurrent save never depends on timing:
- `KILL_AT_RENAME`: dies like kill -9 (os._exit(137): no finally, no cleanup) at the n-th rename
  that moves an entry of a folder, or at the first rename onto a file;
- `PAUSE_AT`: once it has read a file, says so (a flag file) and waits for a go flag; or at its
  first flock of a folder, says so and goes on.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# argv: mode ("folder" or "onto"), path, n, redq args...
KILL_AT_RENAME = r"""
import os, sys
mode, where, nth = sys.argv[1], os.path.realpath(sys.argv[2]), int(sys.argv[3])
seen = [0]
def parent(p):
    return os.path.dirname(os.path.realpath(os.fsdecode(p)))
def hook(event, args):
    if event != "os.rename":
        return
    src, dst = parent(args[0]), parent(args[1])
    if mode == "onto":
        hit = os.path.join(dst, os.path.basename(os.fsdecode(args[1]))) == where
    else:  # an entry of the folder itself, or one moved between two of its folders
        hit = where in (src, dst) or (src != dst and os.path.dirname(src) == where)
    if hit:
        seen[0] += 1
        if seen[0] == nth:
            os._exit(137)
sys.addaudithook(hook)
from redq_cli.cli import main
sys.exit(main(sys.argv[4:]))
"""

# argv: mode, path, paused flag, go flag, redq args... Mode "open": once the file PATH has been
# opened (and so read), at the next file-system call, write PAUSED and wait for GO. Mode "flock":
# at the first flock of the folder PATH (its fd resolved through /proc), write PAUSED and go on
# (the flock then waits its turn, or not).
PAUSE_AT = r"""
import os, sys, time
mode, where, paused, go = sys.argv[1], os.path.realpath(sys.argv[2]), sys.argv[3], sys.argv[4]
done, opened = [False], [False]
LATER = {"open", "os.listdir", "os.scandir", "os.mkdir", "os.rename", "os.remove"}
def hook(event, args):
    if done[0]:
        return
    if mode == "flock" and event == "fcntl.flock":
        hit = os.path.realpath(f"/proc/self/fd/{args[0]}") == where
    elif mode == "open" and event in LATER:
        # an audit hook runs before the call it audits: the file is read by the time of the next
        # call after its open, so the pause comes then
        if opened[0]:
            hit = True
        else:
            opened[0] = event == "open" and isinstance(args[0], (str, bytes, os.PathLike)) and \
                os.path.realpath(os.fsdecode(args[0])) == where
            return
    else:
        return
    if not hit:
        return
    done[0] = True
    open(paused, "w").close()
    end = time.time() + (120 if mode == "open" else 0)
    while not os.path.exists(go) and time.time() < end:
        time.sleep(0.05)
sys.addaudithook(hook)
from redq_cli.cli import main
sys.exit(main(sys.argv[5:]))
"""


def child(script: str, *args, wait: bool = True):
    """`python -c script args` in the repository root (the environment, PYTHONPATH included,
    inherited)."""
    argv = [sys.executable, "-c", script, *[str(a) for a in args]]
    if not wait:
        return subprocess.Popen(
            argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)


def until(condition, seconds: float = 240.0) -> None:
    end = time.time() + seconds
    while not condition():
        if time.time() > end:
            raise TimeoutError(f"waited {seconds:.0f} s")
        time.sleep(0.05)


def two_saves_at_once(
    ledger: Path, first: list, second: list, flags: Path
) -> list[tuple[int, str]]:
    """`redq records save FIRST` paused right after it reads the shared ledger; `SECOND` started
    then, and the first let go once the second has finished or reached the lock on the ledger's
    folder: (exit, output) of each. Without that lock the second saves wholly inside the first's
    read-modify-write of the ledger (the flock of any other file, torch's own, is no signal)."""
    paused, at_lock, go = flags / "first-paused", flags / "second-at-lock", flags / "go"
    one = child(
        PAUSE_AT,
        "open",
        ledger,
        paused,
        go,
        "records",
        "save",
        *first,
        "--ledger",
        ledger,
        wait=False,
    )
    until(lambda: paused.exists() or one.poll() is not None)
    two = child(
        PAUSE_AT,
        "flock",
        ledger.parent,
        at_lock,
        go,
        "records",
        "save",
        *second,
        "--ledger",
        ledger,
        wait=False,
    )
    until(lambda: at_lock.exists() or two.poll() is not None)
    go.write_text("")
    outputs = [proc.communicate(timeout=300) for proc in (one, two)]
    return [(proc.returncode, out + err) for proc, (out, err) in zip((one, two), outputs)]
