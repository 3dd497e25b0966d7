"""Hyperparameter files: --print-config -> file -> --config round trip, precedence, unknown keys,
sweeps."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

from conftest import only_run, redq

SMALL = [
    "--algo",
    "sac",
    "-N",
    "3",
    "--steps",
    "300",
    "--start-steps",
    "256",
    "--batch-size",
    "64",
    "--hidden",
    "32,32",
    "--lr",
    "0.001",
    "--eval-every",
    "0",
    "--threads",
    "1",
    "--env-kwarg",
    "g=9.5",
]
# written by this process at different times or from different command lines, not hyperparameters
NOT_COMPARED = ("created_at", "command", "versions")


def resolved(run: Path) -> dict:
    config = json.loads((run / "config.json").read_text())
    return {k: v for k, v in config.items() if k not in NOT_COMPARED}


def test_print_config_round_trips_to_the_same_config_json(tmp_path):
    code, printed, err = redq(
        "train", "Pendulum-v1", *SMALL, "--runs-dir", tmp_path / "none", "--print-config"
    )
    assert code == 0, err
    assert not (tmp_path / "none").exists()  # printing creates no folder
    options = tomllib.loads(printed)
    assert (
        options["n-critics"] == 3
        and options["policy-hidden"] == options["critic-hidden"] == [32, 32]
        and options["env-kwarg"] == ["g=9.5"]
    )
    assert options["alpha"] == "auto" and options["env"] == "Pendulum-v1"
    file = tmp_path / "sac.toml"
    file.write_text(printed)
    assert redq("train", "--config", file, "--runs-dir", tmp_path / "a", "--quiet")[0] == 0
    assert redq("train", "Pendulum-v1", *SMALL, "--runs-dir", tmp_path / "b", "--quiet")[0] == 0
    from_file, from_flags = resolved(only_run(tmp_path / "a")), resolved(only_run(tmp_path / "b"))
    assert from_file == from_flags
    assert (from_file["n_critics"], from_file["lr"], from_file["env_kwargs"]) == (
        3,
        0.001,
        {"g": 9.5},
    )


def test_flags_on_the_command_line_win_over_the_file(tmp_path):
    file = tmp_path / "f.toml"
    file.write_text(
        'env = "Pendulum-v1"\nalgo = "redq"\nn-critics = 6\nseed = 5\nalpha = 0.2\n'
        'hidden = "64,64"\nstart-steps = 1000\n'
    )
    code, printed, err = redq(
        "train", "--config", file, "-N", "4", "--start-steps", "2000", "--print-config"
    )
    assert code == 0, err
    options = tomllib.loads(printed)
    assert (options["n-critics"], options["start-steps"]) == (4, 2000)  # from the command line
    assert (options["seed"], options["alpha"], options["critic-hidden"], options["algo"]) == (
        5,
        0.2,
        [64, 64],
        "redq",
    )
    assert options["env"] == "Pendulum-v1" and options["utd"] == 20  # the file's algo's preset


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("n-critic = 3\n", "unknown key 'n-critic' (did you mean 'n-critics'?)"),
        ("n_critics = 3\n", "unknown key 'n_critics'"),
        ("config = 'other.toml'\n", "unknown key 'config'"),
        ("[train]\nseed = 1\n", "unknown key 'train'"),
        ("seed = \n", "not valid TOML"),
        ("start-steps = 'many'\n", "--start-steps"),
    ],
)
def test_bad_files_are_one_line_exit_2_and_write_nothing(tmp_path, text, fragment):
    file = tmp_path / "bad.toml"
    file.write_text(text)
    code, _, err = redq("train", "Pendulum-v1", "--config", file, "--runs-dir", tmp_path / "runs")
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and fragment in lines[0], err
    assert not (tmp_path / "runs").exists()


def test_missing_file_is_exit_2(tmp_path):
    code, _, err = redq("train", "--config", tmp_path / "nope.toml", "--print-config")
    assert code == 2 and "does not exist" in err


def test_retired_env_id_in_print_config_is_written_as_its_alias():
    code, printed, err = redq("train", "LunarLander-v2", "--print-config")
    assert code == 0 and tomllib.loads(printed)["env"] == "lunar"
    assert [line for line in err.splitlines() if line] == [
        "note: 'LunarLander-v2' is an id of an older gym release; using 'lunar' instead"
    ]


def test_sweep_config_fixes_options_of_every_run_and_flags_win(tmp_path, monkeypatch):
    import redq_cli.sweep.command as sweep

    requests = []
    monkeypatch.setattr(sweep, "sweep_command", lambda req: requests.append(req) or 0)
    file = tmp_path / "sweep.toml"
    file.write_text(
        'algo = "sac"\nn-critics = [2, 3]\nseed = 4\nsteps = 3000\nstart-steps = 1000\n'
        'hidden = [32, 32]\nlr = 0.001\nenv = "Pendulum-v1"\n'
    )
    code, _, err = redq("sweep", "--config", file, "--start-steps", "500", "--runs-dir", tmp_path)
    assert code == 0, err
    kind, _, configs = sweep.resolve_request(requests[0])
    assert kind == "grid" and sorted(c.n_critics for c in configs) == [2, 3]
    for cfg in configs:
        assert (cfg.algo, cfg.env_id, cfg.seed, cfg.steps) == ("sac", "Pendulum-v1", 4, 3000)
        assert (cfg.policy_hidden, cfg.critic_hidden, cfg.lr, cfg.start_steps) == (
            (32, 32),
            (32, 32),
            0.001,
            500,
        )
    code, _, err = redq(
        "sweep", "--config", file, "-N", "5", "--seeds", "0-1", "--runs-dir", tmp_path
    )
    _, _, configs = sweep.resolve_request(requests[1])
    assert sorted((c.n_critics, c.seed) for c in configs) == [(5, 0), (5, 1)]


def test_sweep_config_refuses_keys_that_cannot_be_fixed(tmp_path):
    file = tmp_path / "sweep.toml"
    file.write_text('name = "one-run"\n')
    code, _, err = redq(
        "sweep", "--config", file, "--env", "Pendulum-v1", "--runs-dir", tmp_path, "--dry-run"
    )
    assert code == 2 and "--name" in err and "cannot pass through" in err
    assert [p.name for p in tmp_path.iterdir()] == ["sweep.toml"]
