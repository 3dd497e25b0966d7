"""Put the tables make-study.sh wrote into the results page: the page's tables are made, never
copied.

    python3 study/page_tables.py lunar|bipedal [--results DIR] [--from TABLES_DIR --to PAGE_FILE]

Reads docs/results/<env>/chapters.md, summary.md and summary-eval.md (the outputs of
study/chapters.py and `redq plot --markdown`) and replaces, in docs/results/<env>.md, the text
between each pair of markers

    <!-- make-study: chapters -->      ... <!-- /make-study: chapters -->
    <!-- make-study: summary -->       ... <!-- /make-study: summary -->
    <!-- make-study: hours-check -->   ... <!-- /make-study: hours-check -->
    <!-- make-study: verdicts -->      ... <!-- /make-study: verdicts -->

with, in turn: the chapters table; one row per configuration with the training return's and the
evaluation's columns side by side (final IQM, P(better than the baseline), steps to the first
threshold) and the hours to the second threshold on the rate clock; each run's measured hours
against its predicted ones; and verdicts.md (verdicts.py), the three-way verdicts. Only cells the
two summaries hold are used, so the page says what the committed tables say. A page without a
marker pair keeps that part as it is; a summary not written yet (no finished record) leaves its
blocks alone. --results names the results folder (a copy of docs/results in the tests).
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
ALGORITHMS = {"SAC": "SAC", "REDQ": "REDQ", "DROQ": "DroQ", "CROSSQ": "CrossQ"}


def tables(markdown: str) -> list[list[dict[str, str]]]:
    """Every pipe table in `markdown`, each a list of rows keyed by its header."""
    found, lines = [], markdown.splitlines()
    i = 0
    while i < len(lines):
        if (
            lines[i].startswith("|")
            and i + 1 < len(lines)
            and re.match(r"^\|[ :\-|]+\|$", lines[i + 1])
        ):
            header = cells(lines[i])
            rows, i = [], i + 2
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(dict(zip(header, cells(lines[i]))))
                i += 1
            found.append(rows)
        else:
            i += 1
    return found


def cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def configuration_name(experiment_id: str) -> str:
    """SAC_alpha0.05 -> 'SAC α=0.05'; REDQ_alphaauto_N5_G5_M2 -> 'REDQ N5 G5 α learned' (M=2
    unsaid)."""
    algo, *parts = experiment_id.split("_")
    shape, alpha, rest = [], [], []
    for part in parts:
        if part.startswith("alpha"):
            value = part[len("alpha") :]
            alpha.append("α learned" if value == "auto" else f"α={value}")
        elif re.fullmatch(r"[NGM]\d+", part):
            shape += [] if part == "M2" else [part]
        elif part.startswith("critic"):
            rest.append(f"critics {part[len('critic') :].replace('x', '×')}")
        else:
            rest.append(part)
    return " ".join([ALGORITHMS.get(algo, algo), *shape, *alpha]) + "".join(f", {r}" for r in rest)


def column(row: dict[str, str], prefix: str) -> str:
    """The cell of the first column whose header starts with `prefix` ('-' where the table has
    none)."""
    return next((value for key, value in row.items() if key.startswith(prefix)), "-")


def summary_block(train_md: str, eval_md: str, settings: dict) -> str:
    train_rows, eval_tables = tables(train_md)[0], tables(eval_md)
    by_eval = {row["configuration"]: row for row in eval_tables[0]} if eval_tables else {}
    first, second = (f"{t:g}" for t in settings["thresholds"][:2])
    baseline = (
        configuration_name(settings["baseline"]) if settings.get("baseline") else "the baseline"
    )
    header = [
        "configuration",
        "runs",
        "final training return, IQM [95% CI]",
        "final evaluation, IQM [95% CI]",
        f"P(better than {baseline}), training / evaluation",
        f"steps to {first} by training return (reached)",
        f"steps to {first} by evaluation (reached)",
        f"hours to {second} by training return, rate clock",
    ]
    lines = ["| " + " | ".join(header) + " |", "| --- | ---: | --- | --- | --- | --- | --- | --- |"]
    for row in train_rows:
        evaluation = by_eval.get(row["configuration"], {})
        p_train, p_eval = column(row, "P(better"), column(evaluation, "P(better")
        lines.append(
            "| "
            + " | ".join(
                [
                    configuration_name(row["configuration"]),
                    row["runs"],
                    column(row, "IQM"),
                    column(evaluation, "IQM"),
                    p_train if p_train == "baseline" else f"{p_train} / {p_eval}",
                    column(row, f"steps to {first}:"),
                    column(evaluation, f"steps to {first}:"),
                    column(row, f"hours to {second} "),
                ]
            )
            + " |"
        )
    return "\n".join(lines)


def splice(page: str, name: str, block: str) -> str:
    begin, end = f"<!-- make-study: {name} -->", f"<!-- /make-study: {name} -->"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    return pattern.sub(lambda _: f"{begin}\n{block.strip()}\n{end}", page)


def main(
    env: str, results: Path = RESULTS, tables_from: Path | None = None, page_to: Path | None = None
) -> None:
    """Splice the tables of `tables_from` (default results/<env>/) into results/<env>.md, written
    to `page_to` (default the page itself) through a temporary file renamed into place: a failure
    replaces nothing."""
    out, page_path = tables_from or results / env, results / f"{env}.md"
    page = page_path.read_text()
    if (out / "chapters.md").is_file():
        page = splice(page, "chapters", (out / "chapters.md").read_text())
    if (out / "summary.md").is_file() and (out / "summary.json").is_file():
        train_md = (out / "summary.md").read_text()
        eval_md = (
            (out / "summary-eval.md").read_text() if (out / "summary-eval.md").is_file() else ""
        )
        page = splice(
            page,
            "summary",
            summary_block(train_md, eval_md, json.loads((out / "summary.json").read_text())),
        )
        checks = train_md.split("\n\n", 1)
        if len(checks) == 2 and tables(checks[1]):
            page = splice(page, "hours-check", checks[1])
    if (out / "verdicts.md").is_file():
        page = splice(page, "verdicts", (out / "verdicts.md").read_text())
    target = page_to or page_path
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(page)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


USAGE = "usage: page_tables.py lunar|bipedal [--results DIR] [--from TABLES_DIR --to PAGE_FILE]"

if __name__ == "__main__":
    args = sys.argv[1:]
    results = RESULTS
    if args[1:3] and args[1] == "--results":
        results, args = Path(args[2]), args[:1] + args[3:]
    if (
        not args
        or args[0] not in ("lunar", "bipedal")
        or len(args) not in (1, 5)
        or (len(args) == 5 and (args[1], args[3]) != ("--from", "--to"))
    ):
        sys.exit(USAGE)
    main(
        args[0],
        results,
        tables_from=Path(args[2]) if len(args) == 5 else None,
        page_to=Path(args[4]) if len(args) == 5 else None,
    )
