"""carry-ledger.json: the bytes every carry of a study added, as git stores them, against a cap.

Each carry is one entry (run, step, bytes, when, on which CPU, and an `id`). The entry is written
into the carried record's manifest (record.json) before the record is published, and into the
ledger right after, all under the lock a save holds on the ledger's folder. A kill between the two
leaves a published carry the ledger lacks; the next save finds it by its id (`reconcile`) and adds
it, so the ledger never counts a carry half. Two saves sharing a ledger take turns on the lock, so
neither loses the other's entries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from redq_cli.errors import ConfigError, RunError
from redq_cli.runs.durable import write_json_atomic
from redq_cli.runs.reading import read_json

DEFAULT_CAP_MB = 200.0
Say = Callable[[str], None]


def cap_bytes(cap_mb: float) -> int:
    """--cap-mb as bytes: a finite number of megabytes, zero or more, else ConfigError."""
    number = isinstance(cap_mb, (int, float)) and not isinstance(cap_mb, bool)
    if not number or not math.isfinite(cap_mb) or cap_mb < 0 or cap_mb > 1e9:
        raise ConfigError(f"--cap-mb must be a number of megabytes from 0 to 1e9, got {cap_mb!r}")
    return int(cap_mb * 1e6)


def _is_entry(entry: object) -> bool:
    return isinstance(entry, dict) and type(entry.get("bytes")) is int and entry["bytes"] >= 0


@dataclass
class Ledger:
    """carry-ledger.json: one entry per carry (module docstring)."""

    path: Path
    cap_bytes: int
    entries: list[dict] = field(default_factory=list)

    @classmethod
    def read(cls, path: Path, cap_mb: float) -> "Ledger":
        cap = cap_bytes(cap_mb)
        if path.is_dir():
            raise ConfigError(f"{path} is a folder, not a carry ledger")
        data = read_json(path) if path.exists() else {"carries": []}
        entries = data.get("carries") if isinstance(data, dict) else None
        if not isinstance(entries, list) or not all(map(_is_entry, entries)):
            raise RunError(
                f"{path} is not a carry ledger (a JSON object with a list of carries, "
                "each with a whole number of bytes, zero or more)"
            )
        return cls(path, cap, entries)

    @property
    def total(self) -> int:
        return sum(e["bytes"] for e in self.entries)

    def has(self, entry: dict) -> bool:
        return entry.get("id") is not None and any(e.get("id") == entry["id"] for e in self.entries)

    def add(self, entry: dict) -> None:
        """Append one carry and write the ledger (atomically)."""
        if not self.has(entry):
            self.entries.append(entry)
        write_json_atomic(
            self.path,
            {"cap_bytes": self.cap_bytes, "total_bytes": self.total, "carries": self.entries},
        )

    def reconcile(self, manifests: list[tuple[str, dict]], say: Say) -> None:
        """Add the carries published records hold that the ledger lacks (a save killed between
        the two)."""
        for name, manifest in manifests:
            entry = manifest.get("carry")
            if _is_entry(entry) and entry.get("id") is not None and not self.has(entry):
                self.add(entry)
                say(
                    f"recovered {name}: the ledger lacked its carry at step {entry.get('step')} "
                    f"(an interrupted save); added to {self.path}"
                )


__all__ = ["DEFAULT_CAP_MB", "Ledger", "cap_bytes"]
