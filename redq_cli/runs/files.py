"""Files of a run folder that are not checkpoints: durable writes, JSON, CSV logs, finding runs.

Nothing here imports torch, so `redq ls`, `redq plot` and the CLI's own
checks stay quick to start. The checkpoint store (runs/store.py) writes through
the same durable helpers.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import io
import json
import os
import secrets
import stat
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

from redq_cli.algo.config import RunConfig
from redq_cli.algo.envs import short_name
from redq_cli.errors import CheckpointCorrupt, ConfigError, OutputWriteError, RunError
from redq_cli.runs.paths import RunPaths, create_new, folder_name_problem, open_inside


# ---------------------------------------------------------------------------- small file helpers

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
    (<stem>-1<suffix>, ...), else an existing target is a RunError. On a file system without hard links
    the name is claimed by exclusive create and the file renamed over the empty claim.
    """
    target = Path(target)

    def claim(path: Path) -> bool:
        try:
            os.link(tmp, path)
        except FileExistsError:
            if not numbered:
                raise RunError(f"{path} exists; choose another --out (files are never overwritten)") from None
            return False
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
                raise
            if not create_new(path):
                if not numbered:
                    raise RunError(f"{path} exists; choose another --out (files are never overwritten)") from None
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
        raise OutputWriteError(f"cannot write {path}: {exc.strerror or exc}; nothing was left behind") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return publish(tmp, path, numbered)


def append_line(root: Path, relpath: str, line: str) -> Path:
    """Append one line to a log of a run folder (eval_results.jsonl) without rewriting the file.

    The file is opened inside the run (`open_inside`: no link outside, no FIFO), with O_APPEND, and
    the line written in one call under an exclusive lock of the file (flock), so concurrent commands
    each add their line and lose none; a cut-off last line (a writer killed mid-line) is ended first.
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


def write_json_atomic(path: Path, obj: Any) -> None:
    write_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


MAX_RECORD_BYTES = 16 * 2**20  # config/meta/status records are kilobytes; a bigger one is damage, not data


def regular_file(path: Path, limit: Optional[int] = None) -> Path:
    """`path` if it is absent or a regular file (of at most `limit` bytes); a FIFO or device would block a read."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        return path
    except OSError as exc:
        raise RunError(f"{path} cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise CheckpointCorrupt(f"{path} is not a regular file")
    if limit is not None and info.st_size > limit:
        raise CheckpointCorrupt(f"{path} is {info.st_size} bytes, more than a record of a run can be ({limit})")
    return path


def read_json(path: Path) -> Any:
    """A JSON file; missing or unreadable -> RunError, not JSON -> CheckpointCorrupt (damaged)."""
    try:
        return json.loads(regular_file(path, MAX_RECORD_BYTES).read_bytes())
    except FileNotFoundError:
        raise RunError(f"{path} does not exist") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise CheckpointCorrupt(f"{path} is not valid JSON ({str(exc)[:200]})") from None
    except OSError as exc:
        raise RunError(f"{path} cannot be read ({exc.strerror or exc})") from None


# ---------------------------------------------------------------------------- run folders

def run_config_record(run_dir: Path) -> tuple[dict[str, Any], RunConfig]:
    """The one reader of a run's config.json: (the record as stored, the validated RunConfig).

    Missing or unreadable: RunError; damaged (wrong types, ranges, unknown keys): a one-line RunError
    naming the file (exit 2 in every command); written by a newer redq-cli: NewerFormat.
    """
    path = RunPaths(run_dir).config
    record = read_json(path)
    try:
        return record, RunConfig.from_json(record, source=str(path))
    except ConfigError as exc:
        raise RunError(str(exc)) from None


def read_run_config(run_dir: Path) -> RunConfig:
    """A run's config.json as a validated RunConfig (`run_config_record`)."""
    return run_config_record(run_dir)[1]


def runs_dir_problem(runs_dir: Path) -> str | None:
    """Why run folders cannot be created under `runs_dir`, or None (checked before anything is built)."""
    runs_dir = Path(runs_dir)
    existing = runs_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"--runs-dir {runs_dir}: {existing} is a file, not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"--runs-dir {runs_dir}: {existing} is not writable"
    return None


def check_folder_name(name: str, flag: str = "--name") -> str:
    """`name` if it can be a run or sweep folder (one path component), else RunError (exit 2)."""
    problem = folder_name_problem(name)
    if problem:
        raise RunError(f"{flag} {problem}")
    return name


def numbered_path(folder: Path, stem: str, suffix: str = "",
                  claim: Callable[[Path], bool] = lambda path: not path.exists()) -> Path:
    """folder/<stem><suffix>, else <stem>-1<suffix>, <stem>-2<suffix>, ...: the first one `claim` takes.

    The never-overwrite naming of run folders, set-aside folders and rendered files. `claim(path)` is
    True when the path is now the caller's; by default when nothing is there yet.
    """
    candidate, k = Path(folder) / f"{stem}{suffix}", 0
    while not claim(candidate):
        k += 1
        candidate = Path(folder) / f"{stem}-{k}{suffix}"
    return candidate


def _made_folder(path: Path) -> bool:
    try:
        path.mkdir()
    except FileExistsError:
        return False
    return True


def default_run_name(cfg) -> str:
    """A run's folder name unless --name gives one: `<expid>-<Env>-s<seed>`, e.g. SAC_alpha0.2-LunarLander-s0."""
    return f"{cfg.experiment_id}-{short_name(cfg.env_id)}-s{cfg.seed}"


def check_run_target(runs_dir: Path, name: Optional[str]) -> None:
    """RunError (exit 2) unless a run folder `name` (when given) can be created under `runs_dir`.

    Checked before anything is built (the command line checks it before torch loads), and again
    when the folder is made.
    """
    if name is not None:
        check_folder_name(name)
    problem = runs_dir_problem(runs_dir)
    if problem:
        raise RunError(problem)


def unique_run_dir(runs_dir: Path, name: str) -> Path:
    """Create and return runs_dir/name, or name-1, name-2, ... : never an existing folder.

    The folder is claimed by creating it, so two processes starting the same name get two folders.
    """
    runs_dir = Path(runs_dir)
    check_run_target(runs_dir, name)
    runs_dir.mkdir(parents=True, exist_ok=True)
    return numbered_path(runs_dir, name, claim=_made_folder)


def is_run_dir(path: Path) -> bool:
    return (Path(path) / "config.json").is_file()


def require_run_dir(path: Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise RunError(f"{path} does not exist")
    if not is_run_dir(path):
        raise RunError(f"{path} is not a run folder (no config.json)")
    return path


def find_run_dirs(root: Path) -> list[Path]:
    """`root` itself if it is a run folder, else every run folder below it (sweeps included).

    Folders whose name starts with a dot (e.g. a sweep's `.discarded/`) and
    anything inside `checkpoints/` are not runs.
    """
    root = Path(root)
    if not root.exists():
        raise RunError(f"{root} does not exist")
    if is_run_dir(root):
        return [root]
    if not root.is_dir():
        raise RunError(f"{root} is neither a run folder nor a folder of runs")
    found = []
    for cfg in root.rglob("config.json"):
        parts = cfg.parent.relative_to(root).parts
        if any(p.startswith(".") or p == "checkpoints" for p in parts):
            continue
        found.append(cfg.parent)
    return sorted(found)


def find_latest_run(runs_dir: Path) -> Path:
    """The run folder under runs_dir (searched like `find_run_dirs`, e.g. inside sweeps) updated last."""
    runs_dir = Path(runs_dir)
    runs = find_run_dirs(runs_dir) if runs_dir.is_dir() else []
    if not runs:
        raise RunError(f"no runs found under {runs_dir}/ (train one with `redq train lunar`)")

    def updated(run: Path) -> float:
        files = [run / "episodes.csv", run / "evals.csv", run / "config.json", run / "checkpoints" / "latest"]
        return max((f.lstat().st_mtime for f in files if f.exists()), default=0.0)

    return max(runs, key=updated)


class CsvLog:
    """Append-only CSV with a fixed header, flushed per row so a kill loses at most one row."""

    def __init__(self, path: Path, columns: Iterable[str]) -> None:
        self.path = regular_file(path)
        self.columns = list(columns)
        if not self.path.exists() or self.path.stat().st_size == 0:
            with open(self.path, "w", newline="") as fh:
                csv.writer(fh).writerow(self.columns)

    def append(self, row: dict[str, Any]) -> None:
        with open(self.path, "a", newline="") as fh:
            csv.writer(fh).writerow([_fmt(row[c]) for c in self.columns])

    def truncate_after(self, step: int) -> None:
        """Drop rows with step > `step` (and a cut-off last line) so a resume re-creates them once."""
        rows = read_csv_rows(self.path)
        kept = [r for r in rows if float(r["step"]) <= step]
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.columns)
        for r in kept:
            writer.writerow([r[c] for c in self.columns])
        write_atomic(self.path, buf.getvalue().encode())


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value) if value == value else "nan"
    return value


def read_csv_rows(path: Path) -> list[dict[str, str]]:
    """Rows of a run CSV; a cut-off or malformed line (a run killed mid-write) is skipped."""
    path = regular_file(path)
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        columns = reader.fieldnames or []
        rows = []
        for row in reader:
            if None in row or any(row.get(c) in (None, "") for c in columns):
                continue
            try:
                float(row["step"])
            except (KeyError, ValueError):
                continue
            rows.append(row)
    return rows


