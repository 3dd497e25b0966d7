"""`redq watch`: refuses without a display (pointing to `redq render`), plays eval's episodes in a
window."""

from __future__ import annotations

import json

import pytest
from conftest import copy_run, redq

from redq_cli.analysis.watch import display_available

DISPLAY_VARS = ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")


@pytest.fixture(scope="module")
def run(small_run, tmp_path_factory):
    """A copy of the session's small real run (eval appends its results to the run folder)."""
    return copy_run(small_run, tmp_path_factory.mktemp("watch"))


def watch(*args: str, **env: str):
    """`redq watch` with an environment that names no display except what `env` adds."""
    return redq("watch", *args, env={**{name: None for name in DISPLAY_VARS}, **env})


def test_without_a_display_it_exits_2_with_one_line_pointing_to_render(run):
    proc = watch(str(run))
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"redq render {run}" in lines[0] and "no display" in lines[0] and proc.stdout == ""


def test_with_a_display_it_plays_the_episodes_eval_scores(run):
    # SDL's dummy driver stands in for a display: the env draws in "human" mode into an invisible
    # window
    proc = watch(str(run), "--episodes", "2", "--max-steps", "15", SDL_VIDEODRIVER="dummy")
    assert proc.returncode == 0, proc.stderr
    played = [
        float(line.split("return ")[1].split(",")[0])
        for line in proc.stdout.splitlines()
        if line.startswith("episode ")
    ]
    code, out, _ = redq("eval", run, "--episodes", "2", "--max-steps", "15", "--json")
    assert code == 0
    assert played == pytest.approx(json.loads(out)["returns"], abs=0.005)  # printed with 2 decimals


@pytest.mark.parametrize(
    "environ, platform, expected",
    [
        ({"DISPLAY": ":0"}, "linux", True),
        ({"WAYLAND_DISPLAY": "wayland-0"}, "linux", True),
        ({}, "linux", False),  # SDL would fall back to its invisible off-screen driver
        ({"DISPLAY": ""}, "linux", False),
    ],
)
def test_display_check(environ, platform, expected):
    assert display_available(environ, platform) is expected


def test_bad_counts_are_exit_2(run):
    code, _, err = redq("watch", run, "--episodes", "0")
    assert code == 2 and "--episodes" in err


def test_a_display_that_cannot_be_opened_is_exit_2_not_a_silent_success(run):
    """DISPLAY names no server: SDL would fall back to its off-screen driver and play in no
    window."""
    proc = watch(str(run), "--episodes", "1", DISPLAY=":97")
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert ":97 cannot be opened" in lines[0] and f"redq render {run}" in lines[0]
