"""Does a rerun repeat its original? Compares two runs' episodes.csv and evals.csv, wall-clock
aside.

    python3 study/rerun_check.py ORIGINAL RERUN [--json FILE]

Every column but the wall-clock one (time_s) must be equal as text, row by row: the CSVs hold each
float as Python writes it (repr), so equal text is the same float. Prints one line per CSV:
"identical" with the row count, or the first row where they part (its step and the columns that
differ), and how far apart the two runs end (the last 100 episodes' mean return of each). Exit 0
when both CSVs are identical, 1 when either differs (a result, not an error), 2 on bad input.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

WALL_CLOCK = {"time_s"}


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        raise SystemExit(f"error: {path} is missing")
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def compare(original: list[dict], rerun: list[dict]) -> dict:
    """The first row (0-based) where the two part, the columns that differ there, and the row
    counts."""
    for i, (a, b) in enumerate(zip(original, rerun)):
        differ = sorted(k for k in (a.keys() | b.keys()) - WALL_CLOCK if a.get(k) != b.get(k))
        if differ:
            return {
                "identical": False,
                "first_row": i,
                "step": int(a["step"]),
                "columns": differ,
                "original": {k: a.get(k) for k in differ},
                "rerun": {k: b.get(k) for k in differ},
                "rows": [len(original), len(rerun)],
            }
    same_length = len(original) == len(rerun)
    return {
        "identical": same_length,
        "first_row": None if same_length else min(len(original), len(rerun)),
        "rows": [len(original), len(rerun)],
    }


def last100(rows: list[dict]) -> float | None:
    returns = [float(r["return"]) for r in rows[-100:]]
    return sum(returns) / len(returns) if returns else None


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("original", type=Path)
    parser.add_argument("rerun", type=Path)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    result = {"original": str(args.original), "rerun": str(args.rerun)}
    episodes = [read_rows(run / "episodes.csv") for run in (args.original, args.rerun)]
    for name in ("episodes.csv", "evals.csv"):
        rows = (
            episodes
            if name == "episodes.csv"
            else [read_rows(r / name) for r in (args.original, args.rerun)]
        )
        found = result[name] = compare(*rows)
        if found["identical"]:
            print(f"{name}: identical in every column but the wall clock ({found['rows'][0]} rows)")
        elif "step" in found:
            print(
                f"{name}: they part at row {found['first_row']} (step {found['step']}): "
                f"{', '.join(found['columns'])} {found['original']} against {found['rerun']}"
            )
        else:
            print(
                f"{name}: equal as far as both go, "
                f"{found['rows'][0]} against {found['rows'][1]} rows"
            )
    ends = result["last100"] = [last100(rows) for rows in episodes]
    if None not in ends:
        print(f"last 100 episodes' mean return: {ends[0]:.2f} against {ends[1]:.2f}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    return 0 if result["episodes.csv"]["identical"] and result["evals.csv"]["identical"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
