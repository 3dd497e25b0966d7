"""A clone remakes the results pages from the committed records: `bash docs/results/make-study.sh ENV --media`
on a copy of docs/results writes every table, JSON and PNG byte for byte as committed, and renders the media
with the episode returns of the committed media.txt to 0.1 (an mp4's bytes depend on the encoder)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs/results"
MEDIA = {"figure-strip.png", "grid-video.mp4", "media.txt"}  # re-rendered: compared by their episodes' returns
EPISODE = re.compile(r"return (-?\d+\.\d+), length (\d+)")


def files_under(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def make_study(results: Path, env: str, *options: str) -> subprocess.CompletedProcess:
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])  # redq, python3
    return subprocess.run(["bash", str(results / "make-study.sh"), env, *options], capture_output=True, text=True,
                          env={**os.environ, "PATH": path}, timeout=1800)


@pytest.mark.slow  # a few minutes: every plot of both pages, and Figures 5 and 6 and both grid videos rendered
@pytest.mark.parametrize("env", ["lunar", "bipedal"])
def test_a_clone_remakes_the_page_byte_for_byte(env, tmp_path):
    copy = shutil.copytree(RESULTS, tmp_path / "results")
    before = files_under(copy)  # as committed (in a checkout without local edits)
    media = (copy / env / "media.txt").is_file()
    made = make_study(copy, env, *(["--media"] if media else []))
    assert made.returncode == 0, made.stderr[-2000:]
    after = files_under(copy)
    assert sorted(after) == sorted(before)  # nothing left out, nothing new
    changed = [name for name in before if before[name] != after[name] and Path(name).name not in MEDIA]
    assert changed == []
    if media:
        committed = EPISODE.findall(before[f"{env}/media.txt"].decode())
        remade = EPISODE.findall((copy / env / "media.txt").read_text())
        assert committed and len(remade) == len(committed)
        for (r0, n0), (r1, n1) in zip(committed, remade):
            assert abs(float(r0) - float(r1)) <= 0.1 and n0 == n1
