"""Env names: retired ids of our envs map to the current name with a note; unknown names get
suggestions."""

import subprocess
import sys

import pytest
from conftest import redq

from redq_cli.algo.config import ConfigError
from redq_cli.algo.envs import resolve_env


@pytest.mark.parametrize(
    "old, env_id, kwargs",
    [
        ("LunarLander-v2", "LunarLander-v3", {"continuous": True}),
        ("LunarLanderContinuous-v2", "LunarLander-v3", {"continuous": True}),
        ("lunarlander-v2", "LunarLander-v3", {"continuous": True}),
        ("BipedalWalker-v2", "BipedalWalker-v3", {}),
        ("BipedalWalkerHardcore-v2", "BipedalWalkerHardcore-v3", {}),
    ],
)
def test_retired_ids_map_to_the_current_name_with_one_note(old, env_id, kwargs):
    notes = []
    spec = resolve_env(old, note=notes.append)
    assert (spec.env_id, spec.kwargs) == (env_id, kwargs)
    assert len(notes) == 1 and old in notes[0] and "\n" not in notes[0]


def test_registered_ids_and_aliases_give_no_note():
    notes = []
    assert (
        resolve_env("LunarLanderContinuous-v3", note=notes.append).env_id
        == "LunarLanderContinuous-v3"
    )
    assert resolve_env("lunar", note=notes.append).env_id == "LunarLander-v3"
    assert notes == []


@pytest.mark.parametrize(
    "typo, suggested",
    [
        ("lunr", "'lunar'"),
        ("bipedl", "'bipedal'"),
        ("Pendulm-v1", "'Pendulum-v1'"),
        ("LunarLander-v1", "'lunar'"),  # close to the retired id, which suggests what it maps to
        ("BipedalWalker-v4", "'BipedalWalker-v3'"),
    ],
)
def test_unknown_names_suggest_the_nearest_aliases_and_ids(typo, suggested):
    with pytest.raises(ConfigError) as info:
        resolve_env(typo)
    message = str(info.value)
    assert (
        "did you mean" in message and suggested in message.split("did you mean", 1)[1].split("(")[0]
    )


def test_nothing_close_gives_no_suggestion():
    with pytest.raises(ConfigError) as info:
        resolve_env("qqqqqqqqqq")
    assert "did you mean" not in str(info.value) and "unknown environment 'qqqqqqqqqq'" in str(
        info.value
    )


def test_typo_on_the_command_line_is_one_line_exit_2(tmp_path):
    proc = redq("train", "lunr", "--runs-dir", tmp_path / "runs")
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "did you mean 'lunar'" in lines[0]
    assert not (tmp_path / "runs").exists()


def test_version_prints_the_metadata_version_without_importing_torch():
    from importlib.metadata import version

    code = (
        "import sys; from redq_cli.cli import main; rc = main(['--version']); "
        "print('torch' in sys.modules); sys.exit(rc)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == [f"redq-cli {version('redq-cli')}", "False"]
