"""bench/results/attacks.json: each pass of bench/attacks.py (before and after a fix), and both side
by side."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path


def record(
    path: Path, label: str, results: list[dict], commit: str = "", merge: bool = False
) -> None:
    """Put `results` under passes[label] of the JSON file (and at its top level for 'after'); with
    `merge`, they replace only the attacks of the same names there (a rerun of some attacks keeps
    the others)."""
    doc = json.loads(path.read_text()) if path.exists() else {}
    if merge and label in doc.get("passes", {}):
        names = {r["attack"] for r in results}
        results = [r for r in doc["passes"][label]["results"] if r["attack"] not in names] + results
    import redq_cli

    code = (
        Path(redq_cli.__file__).resolve().parents[1]
    )  # the code attacked (PYTHONPATH may name another tree)
    commit = (
        commit
        or subprocess.run(
            ["git", "-C", str(code), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
    )
    held = sum(r["held"] for r in results)
    entry = {"commit": commit, "held": held, "broke": len(results) - held, "results": results}
    doc.setdefault("passes", {})[label] = entry
    if label == "after":
        doc.update(held=held, broke=len(results) - held, results=results)
    doc.update(side_by_side(doc["passes"]))
    path.write_text(json.dumps(doc, indent=1))


def side_by_side(passes: dict) -> dict:
    """Every attack once, with what it did under 'before' (the unfixed code) and 'after', and the
    counts of held and broke per class under each: the comparison docs/reliability.md's table is
    made from."""
    labels = [label for label in ("before", "after") if label in passes]
    attacks: dict[str, dict] = {}
    for label in labels:
        for r in passes[label]["results"]:
            row = attacks.setdefault(
                r["attack"],
                {"attack": r["attack"], "class": r.get("class", ""), "does": r.get("does", "")},
            )
            row[label] = {
                "held": r["held"],
                "exit": r["exit"],
                "problems": r["problems"],
                "evidence": r["last_line"],
                "seconds": r.get("seconds"),
            }
    by_class: dict[str, dict] = {}
    for row in attacks.values():
        for label in labels:
            if label in row:
                counts = by_class.setdefault(row["class"], {}).setdefault(
                    label, {"held": 0, "broke": 0}
                )
                counts["held" if row[label]["held"] else "broke"] += 1
    return {"attacks": list(attacks.values()), "by_class": by_class}


def markdown_table(doc: dict) -> str:
    """docs/reliability.md's table of the second pass: per class held/broke before and after, then
    each attack."""

    def outcome(side: dict | None) -> str:
        if side is None:
            return "not run"
        if side["held"]:
            return f"held (exit {side['exit']})"
        return f"broke: {', '.join(side['problems'])}"

    rows = [row for row in doc["attacks"] if not row["class"].endswith("(first pass)")]
    lines = ["| class | before: held / broke | after: held / broke |", "| --- | --- | --- |"]
    for klass, counts in doc["by_class"].items():
        if klass.endswith("(first pass)"):
            continue
        before, after = counts.get("before", {}), counts.get("after", {})
        lines.append(
            f"| {klass} | {before.get('held', 0)} / {before.get('broke', 0)} | "
            f"{after.get('held', 0)} / {after.get('broke', 0)} |"
        )
    lines += [
        "",
        "| attack | class | before | after | what redq said after (last line, paths shortened) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        said = (row.get("after") or {}).get("evidence", "").replace("|", "\\|")[:110]
        lines.append(
            f"| {row['attack']} | {row['class']} | {outcome(row.get('before'))} | "
            f"{outcome(row.get('after'))} | {said} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(
        markdown_table(
            json.loads(
                Path(sys.argv[1] if len(sys.argv) > 1 else "bench/results/attacks.json").read_text()
            )
        )
    )
