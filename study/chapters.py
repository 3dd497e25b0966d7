"""Where this repository's study stands, chapter by chapter: docs/results/<env>/chapters.md.

    python3 study/chapters.py lunar|bipedal [--records DIR] [--rates FILE]

The study's plan (study/plans/<env>.toml) calls its parts chapters; this prints the table of
`redq records progress RECORDS --plan study/plans/<env>.toml --markdown [--rates FILE]` with the
page's column names (chapter, what it decides). RECORDS defaults to docs/results/<env>/runs.
Exit codes as that command's: 1 when a chapter's record is incomplete or unreadable, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from redq_cli.errors import ConfigError, RunError
from redq_cli.sweep.plan_progress import progress_command

STUDY = Path(__file__).resolve().parent
RESULTS = STUDY.parent / "docs" / "results"
HEADINGS = ("chapter", "what it decides")


def plan_file(env: str) -> Path:
    return STUDY / "plans" / f"{env}.toml"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("env", choices=["lunar", "bipedal"])
    parser.add_argument("--records", type=Path, help="[default: docs/results/<env>/runs]")
    parser.add_argument("--rates", type=Path, help="a rate file: the core-hours left on its clock")
    args = parser.parse_args(argv)
    records = args.records or RESULTS / args.env / "runs"
    try:
        return progress_command(records, plan_file(args.env), True, args.rates, headings=HEADINGS)
    except (ConfigError, RunError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
