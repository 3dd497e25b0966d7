"""Reading a run folder's records: regular files of a bounded size, JSON, and the one config.json
reader.

A FIFO or a device where a record should be would block a read or never end, and a record of many
megabytes is damage, not data: both are refused before anything is read. Nothing here imports torch,
so `redq ls`, `redq plot` and the CLI's own checks stay quick to start.
"""

from __future__ import annotations

import json
import stat
from pathlib import Path
from typing import Any, Optional

from redq_cli.algo.config import RunConfig
from redq_cli.errors import CheckpointCorrupt, ConfigError, RunError
from redq_cli.runs.config_format import config_from_record
from redq_cli.runs.paths import RunPaths

# config/meta/status records are kilobytes; a bigger one is damage, not data
MAX_RECORD_BYTES = 16 * 2**20


def regular_file(path: Path, limit: Optional[int] = None) -> Path:
    """`path` if it is absent or a regular file (of at most `limit` bytes); a FIFO or device would
    block a read."""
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
        raise CheckpointCorrupt(
            f"{path} is {info.st_size} bytes, more than a record of a run can be ({limit})"
        )
    return path


def read_json(path: Path) -> Any:
    """A JSON file; missing or unreadable -> RunError, not JSON -> CheckpointCorrupt (damaged)."""
    try:
        return json.loads(regular_file(path, MAX_RECORD_BYTES).read_bytes())
    except FileNotFoundError:
        raise RunError(f"{path} does not exist") from None
    # JSONDecodeError and UnicodeDecodeError are ValueErrors
    except (ValueError, RecursionError) as exc:
        raise CheckpointCorrupt(f"{path} is not valid JSON ({str(exc)[:200]})") from None
    except OSError as exc:
        raise RunError(f"{path} cannot be read ({exc.strerror or exc})") from None


def run_config_record(run_dir: Path) -> tuple[dict[str, Any], RunConfig]:
    """The one reader of a run's config.json: (the record as stored, the validated RunConfig).

    Missing or unreadable: RunError; damaged (wrong types, ranges, unknown keys): a one-line
    RunError naming the file (exit 2 in every command); written by a newer redq-cli: NewerFormat.
    """
    path = RunPaths(run_dir).config
    record = read_json(path)
    try:
        return record, config_from_record(record, source=str(path))
    except ConfigError as exc:
        raise RunError(str(exc)) from None


def read_run_config(run_dir: Path) -> RunConfig:
    """A run's config.json as a validated RunConfig (`run_config_record`)."""
    return run_config_record(run_dir)[1]
