"""How durations, optional numbers and timestamps are written, in one module that imports nothing heavy.

The training display, the sweep overview, `redq ls`, the end-of-training
summary and the frame-strip captions all print through these, so a number
reads the same wherever it appears; status.json, config.json and
eval_results.jsonl and a sweep's manifest.json stamp their times with
`now_iso` (UTC, ISO 8601, ending in Z); `parse_iso` reads those and the forms
earlier versions wrote ('+00:00' in run files, a sweep's local '+0100').
"""

from __future__ import annotations

import datetime as dt
import re
from typing import Any, Optional

_COMPACT_OFFSET = re.compile(r"([+-]\d{2})(\d{2})$")  # strftime's %z: +0100


def now_iso() -> str:
    """The current UTC time to the second, ISO 8601 ending in Z: '2026-12-15T21:30:00Z'."""
    return dt.datetime.now(dt.timezone.utc).replace(tzinfo=None).isoformat(timespec="seconds") + "Z"


def parse_iso(text: str) -> dt.datetime:
    """A timestamp `now_iso` wrote, or an earlier version's ('+00:00', or a sweep's local %z '+0100'),
    as an aware datetime. ValueError (TypeError for a non-string) when it is neither."""
    text = text.strip()
    if text.endswith("Z"):
        text = text[:-1] + "+00:00"
    return dt.datetime.fromisoformat(_COMPACT_OFFSET.sub(r"\1:\2", text))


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
