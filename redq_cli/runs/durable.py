"""Durable writes of a run folder's files, and write-then-publish for the outputs a command
announces.

A record (config.json, status.json, a pointer) is replaced atomically (`write_atomic`); a new output
(a video, a strip, a record) is written under a hidden temporary name and published under a final
name claimed atomically (`publish`, `write_new`), so it is never half there and two commands never
take one name; a log line is appended under a lock (`append_line`). Nothing here imports torch.
"""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import secrets
from pathlib import Path
from typing import Any, Callable

from redq_cli.errors import NotFinite, OutputWriteError, RunError
from redq_cli.runs.paths import RunPaths, create_new, open_inside


def fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_durable(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def write_atomic(path: Path, data: bytes) -> None:
    """Write to a temporary sibling, fsync, rename over `path`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{secrets.token_hex(4)}")
    try:
        write_bytes_durable(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def temporary_sibling(path: Path) -> Path:
    """A hidden temporary name beside `path` (.<name>.tmp-<hex><suffix>), for write-then-publish."""
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp-{secrets.token_hex(4)}{path.suffix}")


def publish(tmp: Path, target: Path, numbered: bool = True) -> Path:
    """Give the finished file `tmp` its final name, never replacing a file, and return that name.

    The name is claimed atomically with a hard link (it fails when the name exists), so two commands
    finishing at once never publish the same name: with `numbered` the next free name is taken
    (<stem>-1<suffix>, ...), else an existing target is a RunError. On a file system without hard
    links the name is claimed by exclusive create and the file renamed over the empty claim.
    """
    target = Path(target)

    def claim(path: Path) -> bool:
        try:
            os.link(tmp, path)
        except FileExistsError:
            if not numbered:
                raise RunError(
                    f"{path} exists; choose another --out (files are never overwritten)"
                ) from None
            return False
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
                raise
            if not create_new(path):
                if not numbered:
                    raise RunError(
                        f"{path} exists; choose another --out (files are never overwritten)"
                    ) from None
                return False
            os.replace(tmp, path)
        return True

    try:
        final = numbered_path(target.parent, target.stem, target.suffix, claim=claim)
    finally:
        Path(tmp).unlink(missing_ok=True)
    fsync_dir(final.parent)
    return final


def write_new(path: Path, data: bytes, numbered: bool = True) -> Path:
    """Write a new output file (a strip, a PNG): durably under a temporary name, then `publish` it.

    A failed write (a full disk) leaves nothing behind and is an OutputWriteError (exit 1)."""
    tmp = temporary_sibling(path)
    try:
        write_bytes_durable(tmp, data)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputWriteError(
            f"cannot write {path}: {exc.strerror or exc}; nothing was left behind"
        ) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return publish(tmp, path, numbered)


def append_line(root: Path, relpath: str, line: str) -> Path:
    """Append one line to a log of a run folder (eval_results.jsonl) without rewriting the file.

    The file is opened inside the run (`open_inside`: no link outside, no FIFO), with O_APPEND, and
    the line written in one call under an exclusive lock of the file (flock), so concurrent commands
    each add their line and lose none; a cut-off last line (a writer killed mid-line) is ended
    first.
    """
    path = RunPaths(root).file(*Path(relpath).parts)
    data = (line.rstrip("\n") + "\n").encode()
    try:
        with open_inside(root, relpath, "ab") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            size = os.fstat(fh.fileno()).st_size
            if size and os.pread(fh.fileno(), 1, size - 1) != b"\n":
                data = b"\n" + data
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise OutputWriteError(f"cannot append to {path}: {exc.strerror or exc}") from None
    return path


def json_text(obj: Any, where: Path | str, indent: int | None = 2, refuse: bool = True) -> str:
    """`obj` as strict JSON, the one way the tool writes a JSON record or line: NaN and infinity
    are not JSON (a reader such as jq or JSON.parse refuses the whole file), so a non-finite number
    is a NotFinite (exit 1) naming `where`, and nothing is written; with `refuse=False` it is
    written as null, "not known" to every reader (a record such as status.json must be kept)."""
    if not refuse:
        obj = _finite_or_null(obj)
    try:
        return json.dumps(obj, indent=indent, allow_nan=False)
    except ValueError as exc:
        if "JSON compliant" not in str(exc):
            raise
        raise NotFinite(
            f"not writing {where}: it would hold a number that is NaN or infinite, "
            f"which JSON cannot say ({_non_finite_key(obj)})"
        ) from None


def _finite_or_null(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {key: _finite_or_null(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_null(value) for value in obj]
    return obj


def _non_finite_key(obj: Any, at: str = "") -> str:
    """The first place in `obj` holding NaN or infinity, as a dotted key, for the error message."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return f"{at or 'the value'} = {obj}"
    items = (
        obj.items()
        if isinstance(obj, dict)
        else enumerate(obj)
        if isinstance(obj, (list, tuple))
        else ()
    )
    for key, value in items:
        found = _non_finite_key(value, f"{at}.{key}" if at else str(key))
        if found:
            return found
    return ""


def write_json_atomic(path: Path, obj: Any) -> None:
    """A record (status.json, a manifest, a rate cache), replaced atomically; a NaN or infinity
    in it (a diverged run's last-100 return) is written as null: the record stays valid JSON."""
    write_atomic(path, (json_text(obj, path, refuse=False) + "\n").encode())


def numbered_path(
    folder: Path,
    stem: str,
    suffix: str = "",
    claim: Callable[[Path], bool] = lambda path: not path.exists(),
) -> Path:
    """folder/<stem><suffix>, else <stem>-1<suffix>, <stem>-2<suffix>, ...: the first one `claim`
    takes.

    The never-overwrite naming of run folders, set-aside folders and rendered files. `claim(path)`
    is True when the path is now the caller's; by default when nothing is there yet.
    """
    candidate, k = Path(folder) / f"{stem}{suffix}", 0
    while not claim(candidate):
        k += 1
        candidate = Path(folder) / f"{stem}-{k}{suffix}"
    return candidate
