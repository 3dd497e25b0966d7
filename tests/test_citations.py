"""Every `x.py` or `path/to/x.py` that a docstring, comment or doc cites is a file that exists.

A cited path resolves when it names a file relative to the repository, to redq_cli/, to the
citing file's own folder or to one of redq_cli's layer folders (so `store.py` inside runs/ and
`algo/nets.py` anywhere both count). The few mentions of files that are meant not to exist
(the old flat layout, history, a file an attack writes) are listed below with why.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "redq_cli"
CITED_PATH = re.compile(r"(?<![\w/.-])((?:[\w.-]+/)*[\w-]+\.py)\b")

# (citing file, cited path): mentions of files that do not exist on purpose.
NOT_FILES = {
    # where rate files were written before study/rates.py (the message names both)
    ("redq_cli/analysis/rate_clock.py", "bench/study_rates.py"),
    ("bench/attacks.py", "evilmod.py"),  # the file the attack plants in a run folder
    ("bench/compare.py", "redq_cli/agent.py"),  # a baseline checkout from before the layer folders
    ("tests/test_layers.py", "tool.py"),  # the made-up bench script of the import check's self-test
}


def citing_files() -> list[Path]:
    """The package, tests, the test kit, bench scripts and docs (not docs/results/, the lead's; not
    this file's own examples)."""
    files = (
        sorted(PACKAGE.rglob("*.py"))
        + sorted((ROOT / "tests").glob("*.py"))
        + sorted((ROOT / "testkit").glob("*.py"))
        + sorted((ROOT / "bench").glob("*.py"))
        + sorted((ROOT / "bench").glob("*.md"))
        + sorted((ROOT / "docs").glob("*.md"))
        + [ROOT / "README.md"]
    )
    return [path for path in files if path != Path(__file__).resolve()]


def search_folders() -> list[Path]:
    """The repository, the package and its layer folders, and the test, test-kit and bench
    folders."""
    return (
        [ROOT, PACKAGE]
        + sorted(p for p in PACKAGE.rglob("*") if p.is_dir() and p.name != "__pycache__")
        + [ROOT / "tests", ROOT / "testkit", ROOT / "bench"]
    )


def unresolved(path: Path, text: str, folders: list[Path]) -> list[str]:
    """'file:line: cited' for every cited .py path in `text` that names no file."""
    rel = str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        for match in CITED_PATH.finditer(line):
            cited = match.group(1)
            if (rel, cited) in NOT_FILES:
                continue
            if not any((folder / cited).is_file() for folder in [*folders, path.parent]):
                found.append(f"{rel}:{number}: {cited}")
    return found


def test_every_cited_python_file_exists():
    folders = search_folders()
    stale = [hit for path in citing_files() for hit in unresolved(path, path.read_text(), folders)]
    assert not stale, "cited files that do not exist:\n" + "\n".join(stale)


def test_the_check_finds_a_stale_citation():
    text = (
        "see runs/store.py and store.py; the old sweep_args.py and redq_cli/runs_table.py are gone"
    )
    assert unresolved(ROOT / "docs" / "x.md", text, search_folders()) == [
        "docs/x.md:1: sweep_args.py",
        "docs/x.md:1: redq_cli/runs_table.py",
    ]
