"""The seam between the tool and this repository's study: study/ calls redq_cli, never the reverse,
and no module of redq_cli is named after the study."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "redq_cli"
STUDY_NAMES = ("study", "campaign", "chapter", "page_tables", "verdicts", "final_evals")


def imported(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
    return found


def test_the_package_never_imports_the_study():
    modules = {p.stem for p in (ROOT / "study").glob("*.py")}
    wrong = [
        f"{path.relative_to(ROOT)}: {name}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for name in imported(path)
        if name.split(".")[0] in {"study", *modules}
    ]
    assert wrong == []


def test_no_module_of_the_package_is_named_after_the_study():
    named = [
        str(p.relative_to(ROOT))
        for p in PACKAGE.rglob("*.py")
        if any(word in p.stem for word in STUDY_NAMES)
    ]
    assert named == []


def test_the_study_scripts_use_the_package_not_a_copy_of_it():
    """Every study script that reads records does it through redq_cli (its readers, its checks)."""
    for name in ("chapters.py", "rates.py", "verdicts.py"):
        assert any(m.startswith("redq_cli") for m in imported(ROOT / "study" / name)), name
