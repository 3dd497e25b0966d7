"""How durations, optional numbers and timestamps are written, in one module that imports nothing
heavy.

The training display, the sweep overview, `redq ls`, the end-of-training
summary and the frame-strip captions all print through these, so a number
reads the same wherever it appears; status.json, config.json and
eval_results.jsonl and a sweep's manifest.json stamp their times with
`now_iso` (UTC, ISO 8601, ending in Z); `parse_iso` reads those and the forms
earlier versions wrote ('+00:00' in run files, a sweep's local '+0100').
`shorten_middle` and `pack_fields` fit a line to a terminal's width (the live display).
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
    """A timestamp `now_iso` wrote, or an earlier version's ('+00:00', or a sweep's local %z
    '+0100'), as an aware datetime. ValueError (TypeError for a non-string) when it is neither."""
    text = text.strip()
    if text.endswith("Z"):
        text = text[:-1] + "+00:00"
    return dt.datetime.fromisoformat(_COMPACT_OFFSET.sub(r"\1:\2", text))


def hms(seconds: Optional[float]) -> str:
    """Whole seconds as H:MM:SS, like the report's captions (3.2 -> '0:00:03', 90000 -> '25:00:00');
    '-' for None."""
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


def shorten_middle(text: str, width: int) -> str:
    """`text` in at most `width` characters: its start and end (a run's seed) around an ellipsis."""
    if len(text) <= width:
        return text
    if width <= 1:
        return text[:width]
    tail = (width - 1) // 2
    return text[: width - 1 - tail] + "…" + (text[-tail:] if tail else "")


def pack_fields(fields: list[str], width: int, sep: str, indent: str = "") -> list[str]:
    """The fields joined by `sep` into lines of at most `width` characters, broken only between
    fields (a field wider than a line is shortened): a narrow screen never cuts a number in two."""
    lines: list[str] = []
    for field in fields:
        field = shorten_middle(field, width - len(indent))
        if lines and len(lines[-1]) + len(sep) + len(field) <= width:
            lines[-1] += sep + field
        else:
            lines.append(indent + field)
    return lines
