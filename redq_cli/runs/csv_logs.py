"""A run's CSV logs (episodes.csv, evals.csv): appended a row at a time, cut back on resume, read
leniently."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Iterable

from redq_cli.errors import Warn, warn_stderr
from redq_cli.runs.durable import write_atomic
from redq_cli.runs.reading import regular_file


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
        """Drop rows with step > `step` (and a cut-off last line) so a resume re-creates them
        once."""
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


# A line longer than this is no row of ours (the csv module's own field limit is 128 KB).
MAX_LINE_BYTES = 128 * 1024
_NAMED_LINES = 3  # bad lines named one by one per file; the rest are counted


def read_csv_rows(path: Path, warn: Warn = warn_stderr) -> list[dict[str, str]]:
    """Rows of a run CSV; a cut-off or malformed line (a run killed mid-write) is skipped.

    The file is judged line by line: a line over MAX_LINE_BYTES or one that is not UTF-8 is skipped
    with a warning that names the file (its run) and the line, never an error for the whole file."""
    path = regular_file(path)
    if not path.exists():
        return []
    kept, bad = [], []
    for number, raw in enumerate(path.read_bytes().split(b"\n"), 1):
        if len(raw) > MAX_LINE_BYTES:
            bad.append(f"line {number} is {len(raw):,} bytes, longer than a row can be")
            continue
        try:
            kept.append(raw.decode("utf-8"))
        except UnicodeDecodeError:
            bad.append(f"line {number} is not UTF-8 text")
    if bad:
        more = f"; and {len(bad) - _NAMED_LINES} more such lines" if len(bad) > _NAMED_LINES else ""
        warn(f"warning: {path}: {'; '.join(bad[:_NAMED_LINES])}{more}; skipped")
    reader = csv.DictReader(io.StringIO("\n".join(kept), newline=""))
    columns = reader.fieldnames or []
    rows, not_finite = [], []
    for row in reader:
        if None in row or any(row.get(c) in (None, "") for c in columns):
            continue
        try:
            float(row["step"])
        except (KeyError, ValueError):
            continue
        odd = [c for c in columns if not _finite_or_text(row[c])]
        if odd:  # a NaN or infinite return is no score: a mean, a table cell or JSON of it is NaN
            not_finite.append(f"{odd[0]} {row[odd[0]]} at step {row['step']}")
            continue
        if "time_s" in row and _goes_back(row["time_s"], rows[-1]["time_s"] if rows else "0"):
            # training time only grows: a row before the run began or before the last one is a
            # clock set back (or damage), never negative hours
            not_finite.append(f"time_s {row['time_s']} at step {row['step']} goes back in time")
            continue
        rows.append(row)
    if not_finite:
        extra = len(not_finite) - _NAMED_LINES
        more = f" and {extra} more" if extra > 0 else ""
        warn(
            f"warning: {path}: rows with a number that is not finite, or a time that goes back, "
            "skipped "
            f"({'; '.join(not_finite[:_NAMED_LINES])}{more})"
        )
    return rows


def _goes_back(time_s: str, before: str) -> bool:
    try:
        return float(time_s) < min(float(before), 0.0) or float(time_s) < float(before) - 1.0
    except ValueError:
        return False


def _finite_or_text(value: str) -> bool:
    """False for a field that reads as NaN or infinity (float() takes nan, inf, Infinity, 1e999)."""
    try:
        return math.isfinite(float(value))
    except ValueError:
        return True
