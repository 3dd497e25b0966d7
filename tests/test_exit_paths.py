"""One exit path, validated numbers, check then change (docs/reliability.md, second pass).

Each test fails without its mechanism: cli/app.py's `main` catching every exception class on the
installed Typer, redq_cli/checks.py's rules in TOML files and the API, the thread cap, the folder
name's byte length, resume recording its overrides only after everything is built, and a newer
checkpoint or config format refused without renaming anything.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, redq
from helpers import TORCH_FREE, one_line_error

from testkit.hostile import edit_json, lab, latest_checkpoint, snapshot

EVAL = ["--episodes", "1", "--max-steps", "5"]


@pytest.fixture
def run(small_run, tmp_path):
    return lab(small_run, tmp_path)[0]


# ---------------------------------------------------------------------------- one exit path


@pytest.mark.parametrize(
    "content, fragment",
    [
        ("x = " + "[" * 100_000, "not a usable TOML file"),
        ("steps = " + "9" * 5000, "not a usable TOML file"),
        ("seed = true\n", "'seed' (--seed) must be an integer, got True"),
        ("steps = 300.5\n", "'steps' (--steps) must be an integer, got 300.5"),
        ("lr = true\n", "'lr' (--lr) must be a number, got True"),
        ("quiet = 1\n", "'quiet' (--quiet) must be true or false"),
    ],
)
def test_a_bad_options_file_is_one_line_exit_2(tmp_path, content, fragment):
    (tmp_path / "opts.toml").write_text(content)
    code, _, err = redq(
        "train", "Pendulum-v1", "--config", tmp_path / "opts.toml", "--print-config"
    )
    one_line_error(code, err)
    assert fragment in err


@pytest.mark.parametrize("special", ["fifo", "/dev/zero", "folder"])
def test_an_options_file_that_is_not_a_regular_file_is_refused_without_reading(tmp_path, special):
    path = tmp_path / "opts.toml"
    if special == "fifo":
        os.mkfifo(path)  # reading it would block until a writer came
    elif special == "folder":
        path.mkdir()
    else:
        path = special  # reading it would never end
    code, _, err = redq("train", "Pendulum-v1", "--config", path, "--print-config")
    one_line_error(code, err)
    # a FIFO is read as a pipe (`--config <(printf ...)`), and one no program writes to is refused
    # at once
    assert ("is a pipe" if special == "fifo" else "not a regular file") in err  # long paths are cut


def test_an_exception_outside_the_guard_is_one_line_exit_1(monkeypatch, tmp_path):
    """Anything escaping an option callback ends in main's last clause (the old one named an
    attribute the vendored click lacks, so every such error was an AttributeError traceback)."""
    from redq_cli.cli import train

    def boom(path, command):
        raise RuntimeError("the disk went away\nsecond line")

    monkeypatch.setattr(train, "read_options", boom)
    (tmp_path / "opts.toml").write_text("")
    code, _, err = redq("train", "Pendulum-v1", "--config", tmp_path / "opts.toml")
    assert code == 1 and err.strip().splitlines() == [
        "error: RuntimeError: the disk went away (rerun with --debug for the traceback)"
    ], err
    with pytest.raises(
        RuntimeError, match="the disk went away"
    ):  # --debug lets it through (the traceback)
        redq("--debug", "train", "Pendulum-v1", "--config", tmp_path / "opts.toml")


def test_ctrl_c_while_the_cli_is_imported_is_exit_130_without_a_traceback():
    script = (
        "import builtins, sys\nreal = builtins.__import__\n"
        "def interrupted(name, *args, **kwargs):\n"
        "    if name == 'redq_cli.cli':\n        raise KeyboardInterrupt\n"
        "    return real(name, *args, **kwargs)\n"
        "builtins.__import__ = interrupted\nfrom redq_cli.__main__ import run\nrun()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert proc.returncode == 130 and proc.stderr.strip() == "interrupted", proc.stderr


def test_the_console_script_is_the_guarded_start():
    text = (ROOT / "pyproject.toml").read_text()
    assert 'redq = "redq_cli.__main__:run"' in text


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["train", "Pendulum-v1", "--threads", "1000000000"], "--threads must be in 0..1024"),
        (
            ["sweep", "--algo", "sac", "--threads", "1000000000", "--dry-run"],
            "--threads must be in 0..1024",
        ),
        (["train", "Pendulum-v1", "--name", "é" * 200], "at most 200 characters and 231 bytes"),
    ],
)
def test_huge_threads_and_long_names_are_refused_before_torch(args, fragment):
    """torch.set_num_threads(10**9) kills the process; a 400-byte name fails only when the folder is
    made."""
    proc = subprocess.run(
        [sys.executable, "-c", TORCH_FREE, *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["code"] == 2 and not result["torch"] and fragment in result["err"], result


# ---------------------------------------------------------------------------- validated numbers


@pytest.mark.parametrize(
    "args, fragment",
    [
        (
            ["eval", "RUN", "--checkpoint", "²", *EVAL],
            "--checkpoint must be latest, best or a step number",
        ),
        (["render", "RUN", "--checkpoints", "³,best"], "--checkpoints takes steps"),
        (["render", "RUN", "--fps", "1e308"], "--fps must be in [0.1, 1000]"),
        (["render", "RUN", "--fps", "1e-300"], "--fps must be in [0.1, 1000]"),
        (["train", "Pendulum-v1", "--seed", "٣", "--print-config"], "--seed"),
    ],
)
def test_numbers_are_ascii_and_in_range(run, args, fragment):
    code, _, err = redq(*[run if a == "RUN" else a for a in args])
    one_line_error(code, err)
    assert fragment in err


def test_a_lock_with_an_odd_pid_is_stale_and_a_lock_folder_is_refused(run):
    (run / ".lock").write_text(f"{socket.gethostname()} ²")
    code, out, err = redq("resume", run, "--quiet")
    assert code == 0 and "taking over the stale lock" in out, out + err
    (run / ".lock").mkdir()
    code, _, err = redq("resume", run, "--quiet")
    one_line_error(code, err)
    assert ".lock is not a regular file" in err and (run / ".lock").is_dir()


def api_calls(run):
    from redq_cli import api

    return {
        "train steps=300.5": lambda: api.train_config("Pendulum-v1", "sac", steps=300.5),
        "train seed='3'": lambda: api.train_config("Pendulum-v1", "sac", seed="3"),
        "train n_critics=True": lambda: api.train_config("Pendulum-v1", "redq", n_critics=True),
        "train hidden=[[1]]": lambda: api.train_config("Pendulum-v1", "sac", hidden=[[1]]),
        "train env=5": lambda: api.train_config(5),
        "train an unknown keyword": lambda: api.train("Pendulum-v1", "sac", 300),
        "evaluate episodes='2'": lambda: api.evaluate(run, episodes="2"),
        "evaluate max_steps=2.5": lambda: api.evaluate(run, max_steps=2.5),
        "evaluate seed=True": lambda: api.evaluate(run, seed=True),
        "load_policy '²'": lambda: api.load_policy(run, "²"),
        "load_policy run=3": lambda: api.load_policy(3),
        "load_policy device='gpu'": lambda: api.load_policy(run, device="gpu"),
        "load_runs 123": lambda: api.load_runs(123),
        "load_runs [run, 5]": lambda: api.load_runs([run, 5]),
        "load_curves metric=5": lambda: api.load_curves(run, metric=5),
        "load_curves smooth=0": lambda: api.load_curves(run, smooth=0),
    }


@pytest.mark.parametrize("call", list(api_calls("RUN")))
def test_the_api_raises_config_or_run_errors_for_bad_input(run, call):
    from redq_cli.api import ConfigError, RunError

    with pytest.raises((ConfigError, RunError)) as caught:
        api_calls(run)[call]()
    assert str(caught.value).strip() and "\n" not in str(caught.value)


@pytest.mark.parametrize(
    "obs", [[math.nan, 0, 0], [math.inf, 0, 0], [[0, 0, 0], [0, -math.inf, 0]]]
)
def test_the_policy_refuses_non_finite_observations(small_run, obs):
    from redq_cli import api

    policy = api.load_policy(small_run)
    assert np.isfinite(policy(np.zeros(3))).all()
    with pytest.raises(api.ConfigError, match="finite"):
        policy(np.array(obs))


def test_loading_on_an_absent_cuda_device_says_so(small_run):
    import torch

    from redq_cli import api

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(api.ConfigError, match="no CUDA device is available"):
        api.load_policy(small_run, device="cuda")


# ---------------------------------------------------------------------------- check, then change


@pytest.mark.parametrize(
    "args", [["--device", "cuda:7"], ["--threads", "1000000000"], ["--device", "tpu"]]
)
def test_a_resume_refused_for_its_options_leaves_config_json_as_it_was(run, args):
    import torch

    if torch.cuda.is_available() and "cuda:7" in args:
        pytest.skip("this machine has CUDA")
    before = snapshot(run)
    code, _, err = redq("resume", run, "--steps", "900", *args)
    one_line_error(code, err)
    assert snapshot(run) == before
    code, _, err = redq("resume", run, "--quiet")  # and a plain resume still works
    assert code == 0, err


@pytest.mark.parametrize("command", ["resume", "eval"])
def test_a_checkpoint_of_a_newer_format_is_refused_and_nothing_is_renamed(run, command):
    for ckpt in (run / "checkpoints").glob("step-*"):
        edit_json(ckpt / "meta.json", format_version=2)
    before = snapshot(run)
    code, _, err = redq(command, run, *(EVAL if command == "eval" else ["--quiet"]))
    one_line_error(code, err)
    assert "newer redq-cli (checkpoint format_version 2" in err and "Nothing was changed" in err
    assert snapshot(run) == before and not list((run / "checkpoints").glob("corrupt-*"))


def test_a_newest_checkpoint_of_a_newer_format_is_not_skipped_for_an_older_one(run):
    """A downgrade must not resume from an older checkpoint and overwrite what the newer version
    did."""
    edit_json(latest_checkpoint(run) / "meta.json", format_version=7)
    before = snapshot(run)
    code, _, err = redq("resume", run, "--steps", "400", "--quiet")
    one_line_error(code, err)
    assert "format_version 7" in err and snapshot(run) == before


def test_a_config_json_of_a_newer_version_is_named_as_such(run):
    edit_json(run / "config.json", versions={"redq-cli": "9.0.0"}, replay_ratio=3)
    for args in (["resume", run, "--quiet"], ["eval", run, *EVAL]):
        code, _, err = redq(*args)
        one_line_error(code, err)
        assert "written by redq-cli 9.0.0, newer than this" in err and "replay_ratio" in err


# ---------------------------------------------------------------------------- signals during a save


def test_a_second_signal_during_a_save_lets_it_finish_and_outside_one_gives_up():
    import signal

    from redq_cli.train.stopping import StopFlag, signal_handler

    stop = StopFlag()
    handler = signal_handler(stop)
    handler(signal.SIGINT, None)
    assert stop.requested and stop.reason == "SIGINT"
    with stop.saving():
        handler(signal.SIGINT, None)  # the checkpoint being written is not abandoned
        handler(signal.SIGTERM, None)
    assert not stop.in_save
    with pytest.raises(KeyboardInterrupt):
        handler(signal.SIGINT, None)


def test_giving_up_before_the_save_says_which_checkpoint_is_the_last_complete_one(run, monkeypatch):
    from redq_cli.train.trainer import Trainer

    def interrupted_twice(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "run", interrupted_twice)
    code, _, err = redq("resume", run, "--steps", "400", "--quiet")
    assert code == 1 and err.strip().splitlines()[-1].startswith(
        "error: interrupted again: no checkpoint saved; the last complete one is step 300"
    ), err
