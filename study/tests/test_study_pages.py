"""study/page_tables.py: the results pages' tables are the committed summaries' cells, put in place.

The tests run the script on a copy of the committed outputs (LunarLander's; BipedalWalker's for the
whole page) and read every cell it wrote back against summary.md and summary-eval.md, parsed here by
splitting the lines (not with the script's parser).
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
SCRIPT = ROOT / "study/page_tables.py"


def page_tables():
    spec = importlib.util.spec_from_file_location("page_tables", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rows_of(markdown: str) -> list[list[str]]:
    """The body rows of the first pipe table, as cell lists."""
    lines = [line for line in markdown.split("\n\n")[0].splitlines() if line.startswith("|")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]


def block(page: str, name: str) -> str:
    return page.split(f"<!-- make-study: {name} -->\n", 1)[1].split(
        f"\n<!-- /make-study: {name} -->", 1
    )[0]


def copy_of_results(tmp_path: Path, env: str = "lunar") -> Path:
    (tmp_path / env).mkdir()
    for name in ("chapters.md", "summary.md", "summary.json", "summary-eval.md"):
        shutil.copy(RESULTS / env / name, tmp_path / env / name)
    page = (RESULTS / f"{env}.md").read_text()
    for name in (
        "chapters",
        "summary",
        "hours-check",
    ):  # empty the blocks: the script must refill them
        page = page.replace(block(page, name), "stale")
    (tmp_path / f"{env}.md").write_text(page)
    return tmp_path


def test_the_page_gets_every_cell_from_the_two_summaries(tmp_path):
    results = copy_of_results(tmp_path)
    page_tables().main("lunar", results)
    page = (results / "lunar.md").read_text()
    train = rows_of((results / "lunar" / "summary.md").read_text())
    evaluation = {
        row[1]: row for row in rows_of((results / "lunar" / "summary-eval.md").read_text())
    }
    written = rows_of(block(page, "summary"))
    assert len(written) == len(train) > 0
    for got, row in zip(written, train):
        # summary.md: env, configuration, runs, mean, IQM, P, steps to 200, hours to 200,
        # steps to 100, hours to 100
        assert got[1] == row[2] and got[2] == row[4] and got[3] == evaluation[row[1]][4]
        assert got[4] == (
            "baseline" if row[5] == "baseline" else f"{row[5]} / {evaluation[row[1]][5]}"
        )
        assert (got[5], got[6], got[7]) == (row[6], evaluation[row[1]][6], row[9])
    assert block(page, "chapters") == (results / "lunar" / "chapters.md").read_text().strip()
    assert (
        block(page, "hours-check")
        == (results / "lunar" / "summary.md").read_text().split("\n\n", 1)[1].strip()
    )
    again = page
    page_tables().main("lunar", results)
    assert (results / "lunar.md").read_text() == again  # remaking changes nothing


@pytest.mark.parametrize("env", ["lunar", "bipedal"])
def test_the_committed_page_holds_what_the_script_makes(env, tmp_path):
    results = copy_of_results(tmp_path, env)
    page_tables().main(env, results)
    assert (results / f"{env}.md").read_text() == (RESULTS / f"{env}.md").read_text()


def test_configuration_names_read_as_the_report_writes_them():
    name = page_tables().configuration_name
    assert name("SAC_alpha0.05") == "SAC α=0.05"
    assert name("REDQ_alpha0.2_N5_G5_M2") == "REDQ N5 G5 α=0.2"
    assert name("REDQ_alphaauto_N10_G20_M3") == "REDQ N10 G20 M3 α learned"
    assert name("CROSSQ_alphaauto_critic256x256") == "CrossQ α learned, critics 256×256"


def test_a_page_without_markers_is_left_as_it_is(tmp_path):
    results = copy_of_results(tmp_path)
    (results / "lunar.md").write_text("# a page\n\nno markers here\n")
    page_tables().main("lunar", results)
    assert (results / "lunar.md").read_text() == "# a page\n\nno markers here\n"
