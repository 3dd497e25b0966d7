"""How durations, optional numbers and timestamps are written, in one module that imports nothing heavy.

The training display, the sweep overview, `redq ls`, the end-of-training
summary and the frame-strip captions all print through these, so a number
reads the same wherever it appears; status.json, config.json and
eval_results.jsonl stamp their times with `now_iso`.
"""

from __future__ import annotations

import datetime as dt
from typing import Any, Optional


def now_iso() -> str:
    """The current UTC time to the second, ISO 8601: '2026-12-15T21:30:00+00:00'."""
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def hms(seconds: Optional[float]) -> str:
    """Whole seconds as H:MM:SS, like the report's captions (3.2 -> '0:00:03', 90000 -> '25:00:00'); '-' for None."""
    if seconds is None:
        return "-"
    whole = int(round(seconds))
    return f"{whole // 3600}:{whole % 3600 // 60:02d}:{whole % 60:02d}"


def format_optional(value: Any, digits: int = 1) -> str:
    """A float to `digits` decimals, any other value as it prints, or '-' when there is none yet."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def hours_label(hours: float) -> str:
    """'3.42 h' for real runs, '4.5 min' for short ones (which would all read '0.00 h')."""
    return f"{hours:.2f} h" if hours >= 0.1 else f"{hours * 60:.1f} min"
