"""A clone remakes the results pages from the committed records: `bash study/make-study.sh ENV
--media` on a copy of docs/results writes every table, JSON and PNG byte for byte as committed, and
renders the media with the episode returns of the committed media.txt to 0.1 (an mp4's bytes depend
on the encoder)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs/results"
MEDIA = {
    "figure-strip.png",
    "grid-video.mp4",
    "media.txt",
}  # re-rendered: compared by their episodes' returns
EPISODE = re.compile(r"return (-?\d+\.\d+), length (\d+)")


def files_under(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def make_study(results: Path, env: str, *options: str) -> subprocess.CompletedProcess:
    path = os.pathsep.join(
        [str(Path(sys.executable).parent), os.environ.get("PATH", "")]
    )  # redq, python3
    return subprocess.run(
        ["bash", str(ROOT / "study" / "make-study.sh"), env, "--results", str(results), *options],
        capture_output=True,
        text=True,
        env={**os.environ, "PATH": path},
        timeout=1800,
    )


# a few minutes: every plot of both pages, and Figures 5 and 6 and both grid videos rendered
@pytest.mark.slow
@pytest.mark.parametrize("env", ["lunar", "bipedal"])
def test_a_clone_remakes_the_page_byte_for_byte(env, tmp_path):
    copy = shutil.copytree(RESULTS, tmp_path / "results")
    before = files_under(copy)  # as committed (in a checkout without local edits)
    media = (copy / env / "media.txt").is_file()
    made = make_study(copy, env, *(["--media"] if media else []))
    assert made.returncode == 0, made.stderr[-2000:]
    after = files_under(copy)
    assert sorted(after) == sorted(before)  # nothing left out, nothing new
    changed = [
        name for name in before if before[name] != after[name] and Path(name).name not in MEDIA
    ]
    assert changed == []
    if media:
        committed = EPISODE.findall(before[f"{env}/media.txt"].decode())
        remade = EPISODE.findall((copy / env / "media.txt").read_text())
        assert committed and len(remade) == len(committed)
        for (r0, n0), (r1, n1) in zip(committed, remade):
            assert abs(float(r0) - float(r1)) <= 0.1 and n0 == n1
        assert media_commands((copy / env / "media.txt").read_text()) == media_commands(
            before[f"{env}/media.txt"].decode()
        )


def media_commands(media_txt: str) -> list[str]:
    """The commands media.txt keeps, one `$ redq render ...` line before what each printed."""
    return [line[2:] for line in media_txt.splitlines() if line.startswith("$ ")]


def page_commands(page: Path) -> list[str]:
    """The `redq render` commands in the page's code blocks, continuation lines joined."""
    text = re.sub(r" \\\n\s*", " ", page.read_text())
    return [line for line in text.splitlines() if line.startswith("redq render ")]


@pytest.mark.parametrize("env", ["lunar", "bipedal"])
def test_every_media_caption_gives_the_command_that_made_it_seed_included(env):
    """The page shows each strip's and video's command as media.txt has it (make-study.sh --media
    writes both the command and what it printed); the remake above runs it."""
    commands = media_commands((RESULTS / env / "media.txt").read_text())
    assert len(commands) == 2 and "--frames" in commands[0] and "--grid" in commands[1]
    assert all(
        " --seed 0 " in command and f"docs/results/{env}/runs/" in command for command in commands
    )
    assert page_commands(RESULTS / f"{env}.md") == commands


@pytest.mark.slow  # a minute: the records are listed before the check
def test_a_remake_without_media_stops_when_the_media_would_show_other_records(tmp_path):
    """A new record can become the best of its configuration, and the committed media then show
    another record than the page's tables choose: make-study.sh without --media says to remake them
    and leaves every committed file as it was (the CI failure of 2026-12-24: a stale grid video's
    returns)."""
    copy = shutil.copytree(RESULTS, tmp_path / "results")
    media = copy / "lunar" / "media.txt"
    stale = media.read_text().replace(
        "LunarLander-s", "LunarLander-stale-s"
    )  # names no record chosen now
    media.write_text(stale)
    before = files_under(copy)
    made = make_study(copy, "lunar")
    assert made.returncode == 1
    assert "make-study.sh lunar --media" in made.stderr.splitlines()[-1]
    assert files_under(copy) == before
