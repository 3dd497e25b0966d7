"""The documents stay true to the tree: every relative link resolves (file and #anchor), the README
keeps its size budget, and its test command is the one CI runs. Fast: reads text files only."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from conftest import ROOT

README_BUDGET_BYTES = 15_000
DOCUMENTS = sorted(
    [
        ROOT / "README.md",
        *(ROOT / "docs").glob("*.md"),
        *(ROOT / "docs" / "results").glob("*.md"),
        *(ROOT / "bench").glob("*.md"),
        ROOT / "bench" / "results" / "INDEX.md",
    ]
)
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~)")


def prose_lines(text: str) -> list[str]:
    """The lines outside fenced code blocks, with inline code removed
    (a link there is not a link)."""
    lines, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            lines.append(re.sub(r"`[^`]*`", "", line))
    return lines


def heading_anchors(text: str) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces as hyphens."""
    anchors, seen = set(), {}
    fenced = False
    for line in text.splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
        if fenced or not line.startswith("#"):
            continue
        slug = re.sub(r"[^\w\- ]", "", line.lstrip("#").strip().lower()).replace(" ", "-")
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f"{slug}-{count}")
    return anchors


def relative_links(path: Path) -> list[str]:
    return [
        target
        for line in prose_lines(path.read_text())
        for target in LINK.findall(line)
        if not re.match(r"[a-z][a-z0-9+.-]*:", target)
    ]  # http:, https:, mailto: are not checked here


@pytest.mark.parametrize("doc", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_to_an_existing_file_and_heading(doc):
    broken = []
    for target in relative_links(doc):
        file_part, _, anchor = target.partition("#")
        dest = (doc.parent / file_part).resolve() if file_part else doc
        if not dest.exists():
            broken.append(f"{target}: no such file")
            continue
        if anchor and dest.suffix == ".md" and anchor not in heading_anchors(dest.read_text()):
            broken.append(f"{target}: no heading with anchor #{anchor} in {dest.relative_to(ROOT)}")
    assert not broken, f"{doc.relative_to(ROOT)}: " + "; ".join(broken)


def test_the_link_checker_sees_links_and_anchors_as_github_does():
    text = (
        "# A `redq plot`: options\n## CrossQ speed\n## CrossQ speed\n"
        "```\n[x](gone.md)\n```\n[y](here.md#a) `[z](no.md)`\n"
    )
    assert heading_anchors(text) == {"a-redq-plot-options", "crossq-speed", "crossq-speed-1"}
    assert [t for line in prose_lines(text) for t in LINK.findall(line)] == ["here.md#a"]


def test_readme_stays_within_its_budget():
    size = len((ROOT / "README.md").read_bytes())
    assert size <= README_BUDGET_BYTES, f"README.md is {size} bytes; move detail into docs/"


def test_readme_set_up_commands_are_the_ones_ci_runs():
    """The README's second set-up line installs and tests exactly as .ci/run does."""
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    test_line = (
        "python3 -m venv .venv && . .venv/bin/activate && "
        'pip install torch==2.13.0 -e ".[test]" && python -m pytest'
    )
    assert test_line in readme
    assert 'pip install torch==2.13.0 -e ".[test]"' in ci and "python -m pytest" in ci
    assert (
        "redq train lunar" in readme.split(test_line)[0]
    )  # the first set-up line trains before the tests line
