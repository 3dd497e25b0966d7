"""The Python API (redq_cli/api.py): the same runs, policies, evaluations and records as the
commands.

Every comparison is against the command's own output (in-process through `redq_cli.cli.main`) or an
independent recomputation
(the env stepped here, the checkpoint's tensors read here, the CSVs parsed here).
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import ROOT, read_rows, redq

from redq_cli import api

# The same tiny SAC run as testkit/hostile.py's: Pendulum, 300 steps, checkpoints at 100, 150 (the
# evaluation there), 200 and 300, one-episode evaluations at 150 and 300.
OPTIONS = dict(
    steps=300,
    seed=3,
    start_steps=256,
    batch_size=64,
    hidden="32,32",
    threads=1,
    save_every=100,
    keep=5,
    eval_every=150,
    eval_episodes=1,
)
CLI_FLAGS = [
    "--steps",
    "300",
    "--seed",
    "3",
    "--start-steps",
    "256",
    "--batch-size",
    "64",
    "--hidden",
    "32,32",
    "--threads",
    "1",
    "--save-every",
    "100",
    "--keep",
    "5",
    "--eval-every",
    "150",
    "--eval-episodes",
    "1",
    "--quiet",
]
PROVENANCE = {
    "command",
    "created_at",
    "versions",
}  # config.json keys that say when and how, not what


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> api.TrainedRun:
    return api.train(
        "Pendulum-v1", "sac", runs_dir=tmp_path_factory.mktemp("api_runs"), name="run", **OPTIONS
    )


def episode_seed(run_seed: int, i: int) -> int:
    """The documented evaluation seeds (docs/python-api.md, `redq eval --help`)."""
    return 10_000_000 + 1000 * run_seed + i


def csv_columns(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [float(r[k]) for r in rows] for k in rows[0]}


def files_of(run_dir: Path) -> set[str]:
    """Relative paths of the run folder, checkpoint files and pointers included
    (buffer segments have random names)."""
    return {
        str(p.relative_to(run_dir))
        for p in run_dir.rglob("*")
        if p.is_file() and "buffer" not in p.parts and p.name != "status.json"
    }


# ---------------------------------------------------------------------------- train


def test_train_writes_the_run_redq_train_writes(trained, tmp_path):
    code, _, err = redq(
        "train", "Pendulum-v1", "--algo", "sac", *CLI_FLAGS, "--runs-dir", tmp_path, "--name", "run"
    )
    assert code == 0, err
    cli_run = tmp_path / "run"
    assert trained.run_dir.name == "run" and trained.run_dir.parent != tmp_path
    for name in (
        "episodes.csv",
        "evals.csv",
    ):  # the same returns, bit for bit (the CSVs hold repr-exact floats)
        assert read_rows(trained.run_dir / name) == read_rows(cli_run / name), name
    ours, theirs = (json.loads((d / "config.json").read_text()) for d in (trained.run_dir, cli_run))
    assert {k: v for k, v in ours.items() if k not in PROVENANCE} == {
        k: v for k, v in theirs.items() if k not in PROVENANCE
    }
    assert files_of(trained.run_dir) == files_of(cli_run)
    final_api, final_cli = (
        torch.load(d / "checkpoints" / "step-0000000300" / "state.pt", weights_only=True)
        for d in (trained.run_dir, cli_run)
    )
    for key, tensor in final_cli["agent"]["policy"].items():
        assert torch.equal(final_api["agent"]["policy"][key], tensor), key


def test_trained_run_summarises_the_session(trained):
    returns = csv_columns(trained.run_dir / "episodes.csv")["return"]
    evals = csv_columns(trained.run_dir / "evals.csv")["mean_return"]
    assert trained.step == 300 and trained.episodes == len(returns) and not trained.interrupted
    assert trained.last100 == pytest.approx(np.mean(returns[-100:]))
    assert trained.best_eval == pytest.approx(max(evals))
    assert (
        trained.config.algo == "sac"
        and trained.config.n_critics == 2
        and trained.config.policy_hidden == (32, 32)
    )
    assert 0 < trained.train_hours < 1


def test_bad_options_raise_the_commands_message(tmp_path):
    for flags, options in (
        (["--steps", "0"], dict(steps=0)),
        (["-N", "2", "-M", "3"], dict(n_critics=2, m_subset=3)),
        (["--alpha", "-1"], dict(alpha="-1")),
        (["--hidden", "32,a"], dict(hidden="32,a")),
    ):
        code, _, err = redq("train", "Pendulum-v1", *flags, "--runs-dir", tmp_path)
        assert code == 2
        with pytest.raises(api.ConfigError) as caught:
            api.train("Pendulum-v1", runs_dir=tmp_path, **options)
        assert err.strip() == f"error: {caught.value}"
    with pytest.raises(api.ConfigError, match="unknown setting"):
        api.train_config("Pendulum-v1", n_critic=3)
    with pytest.raises(api.ConfigError, match="first argument"):
        api.train_config(env_id="Pendulum-v1")
    assert list(tmp_path.iterdir()) == []  # nothing was created


def test_train_config_takes_the_presets_and_the_commands_defaults():
    cfg = api.train_config("lunar", "redq")
    assert (cfg.env_id, cfg.env_kwargs, cfg.steps) == (
        "LunarLander-v3",
        {"continuous": True},
        200_000,
    )
    assert (cfg.n_critics, cfg.m_subset, cfg.utd, cfg.alpha, cfg.seed) == (10, 2, 20, None, 0)
    assert api.train_config("Pendulum-v1", "sac", alpha="0.2", critic_hidden=(64, 64)).alpha == 0.2
    assert api.train_config("Pendulum-v1", "sac", alpha="auto").alpha is None


def test_importing_the_api_loads_neither_torch_nor_gymnasium():
    code = (
        "import sys, redq_cli.api; "
        "print(sorted(m for m in ('torch', 'gymnasium') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


# ---------------------------------------------------------------------------- load_policy


def test_policy_actions_replay_redq_evals_episodes(trained):
    code, out, err = redq("eval", trained.run_dir, "--episodes", "2", "--json")
    assert code == 0, err
    report = json.loads(out)
    policy = api.load_policy(trained)
    assert isinstance(policy, api.Policy) and isinstance(
        api.evaluate(trained, episodes=1), api.EvalReport
    )
    assert policy.step == report["step"] == 300 and policy.checkpoint.name == report["checkpoint"]
    env = gym.make("Pendulum-v1")
    returns = []
    for i in range(2):
        obs, _ = env.reset(seed=episode_seed(3, i))
        total, done = 0.0, False
        while not done:
            action = policy(obs)
            assert action.shape == (1,) and -2.0 <= action[0] <= 2.0
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    assert returns == report["returns"]
    assert returns == api.evaluate(trained, episodes=2).returns


def test_stochastic_actions_replay_redq_eval_stochastic(trained):
    """A generator seeded with the episode seed, one draw per step: `redq eval --stochastic`'s
    episode."""
    code, out, err = redq("eval", trained.run_dir, "--episodes", "1", "--stochastic", "--json")
    assert code == 0, err
    policy = api.load_policy(trained.run_dir)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=episode_seed(3, 0))
    generator, total, done = torch.Generator().manual_seed(episode_seed(3, 0)), 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(
            policy(obs, deterministic=False, generator=generator)
        )
        total += float(reward)
        done = terminated or truncated
    env.close()
    assert [total] == json.loads(out)["returns"]


def test_policy_is_the_checkpoints_tanh_gaussian(trained):
    """Weights as state.pt holds them; actions = bounds-scaled tanh(mean [+ std * noise]), one or a
    batch."""
    policy = api.load_policy(trained, 200)
    state = torch.load(
        trained.run_dir / "checkpoints" / "step-0000000200" / "state.pt", weights_only=True
    )
    for key, tensor in state["agent"]["policy"].items():
        assert torch.equal(policy.network.state_dict()[key], tensor), key
    assert policy.alpha == pytest.approx(float(state["agent"]["log_alpha"].exp()))
    obs = np.random.default_rng(0).uniform(-1, 1, size=(5, 3)).astype(np.float32)
    weights = state["agent"]["policy"]
    h = torch.as_tensor(obs)
    for layer in (0, 2):
        h = torch.relu(h @ weights[f"trunk.{layer}.weight"].T + weights[f"trunk.{layer}.bias"])
    mean = (h @ weights["mean.weight"].T + weights["mean.bias"]).numpy()
    log_std = np.clip((h @ weights["log_std.weight"].T + weights["log_std.bias"]).numpy(), -20, 2)
    np.testing.assert_allclose(
        policy(obs), 2.0 * np.tanh(mean), rtol=1e-5, atol=1e-6
    )  # Pendulum: [-2, 2]
    noise = torch.randn(mean.shape, generator=torch.Generator().manual_seed(7)).numpy()
    sampled = policy(obs, deterministic=False, generator=torch.Generator().manual_seed(7))
    np.testing.assert_allclose(
        sampled, 2.0 * np.tanh(mean + np.exp(log_std) * noise), rtol=1e-5, atol=1e-6
    )
    single = np.stack([policy(o) for o in obs])
    np.testing.assert_allclose(single, policy(obs), rtol=1e-6, atol=1e-7)
    with pytest.raises(api.ConfigError, match="shape"):
        policy(np.zeros(4, dtype=np.float32))


def test_checkpoint_choice_best_step_and_bad_ones(trained):
    best_name = (trained.run_dir / "checkpoints" / "best").read_text().strip()
    best = api.load_policy(trained, "best")
    assert best.checkpoint.name == best_name and best.step == int(best_name.split("-")[1])
    assert best.meta.best_eval == pytest.approx(trained.best_eval)
    assert api.load_policy(trained, 100).step == api.load_policy(trained, "100").step == 100
    with pytest.raises(
        api.RunError, match=r"no checkpoint at step 250 .*available: 100, 150, 200, 300"
    ):
        api.load_policy(trained, 250)
    for bad in ("bestest", -1, True, 1.5, "1e3"):
        with pytest.raises(
            api.ConfigError, match="checkpoint must be 'latest', 'best' or a step number"
        ):
            api.load_policy(trained, bad)
    with pytest.raises(api.RunError, match="not a run folder|does not exist|no config.json"):
        api.load_policy(trained.run_dir / "checkpoints")


def test_latest_falls_back_past_a_damaged_checkpoint_and_a_step_does_not(trained, tmp_path, capsys):
    run = tmp_path / "copy"
    shutil.copytree(trained.run_dir, run)
    state = run / "checkpoints" / "step-0000000300" / "state.pt"
    state.write_bytes(state.read_bytes()[:100])
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    assert api.load_policy(run).step == 200
    assert "checksum mismatch" in capsys.readouterr().err
    with pytest.raises(api.RunError, match="no readable checkpoint"):
        api.load_policy(run, 300)
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before  # loading changed nothing


def test_evaluate_records_only_when_asked(trained, tmp_path):
    run = tmp_path / "copy"
    shutil.copytree(trained.run_dir, run)
    results = run / "eval_results.jsonl"  # `redq eval` in the other tests wrote some lines already
    results.unlink(missing_ok=True)
    report = api.evaluate(run, "best", episodes=1, bias=True)
    assert not results.exists()
    assert report.bias is not None and report.bias.gamma == pytest.approx(0.99)
    again = api.evaluate(run, "best", episodes=1, bias=True, record=True)
    (line,) = results.read_text().splitlines()
    assert json.loads(line)[
        "returns"
    ] == report.returns == again.returns and "evaluated_at" in json.loads(line)


# ---------------------------------------------------------------------------- runs and curves


def test_load_runs_matches_redq_ls_json(trained):
    code, out, err = redq("ls", trained.run_dir.parent, "--json")
    assert code == 0, err
    rows = json.loads(out)
    records = api.load_runs(trained.run_dir.parent)
    assert [r.name for r in records] == [row["name"] for row in rows] == ["run"]
    record, row = records[0], rows[0]
    returns = csv_columns(trained.run_dir / "episodes.csv")["return"]
    assert record.step_done == row["step"] == 300 and record.state == row["status"] == "finished"
    assert round(record.last100, 2) == row["last100"] and record.last100 == pytest.approx(
        np.mean(returns[-100:])
    )
    assert round(record.best_eval, 2) == row["best_eval"]
    assert record.experiment_id == row["experiment_id"] == "SAC_alphaauto"
    np.testing.assert_array_equal(record.episodes["return"], returns)
    assert (
        api.load_runs([trained.run_dir, trained.run_dir.parent])[0].path == record.path
    )  # each run once


def test_load_curves_are_the_csvs_as_redq_plot_draws_them(trained):
    episodes = csv_columns(trained.run_dir / "episodes.csv")
    (curve,) = api.load_curves(trained.run_dir, smooth=1)
    assert curve.metric == "train" and curve.smooth == 1
    np.testing.assert_allclose(curve.y[: len(episodes["return"])], episodes["return"], rtol=1e-12)
    np.testing.assert_array_equal(curve.x[: len(episodes["step"])], episodes["step"])
    assert curve.x[-1] == 300  # held out to the step the run reached
    (evals,) = api.load_curves(trained.run_dir, metric="eval")
    assert evals.smooth == 1 and list(evals.x) == csv_columns(trained.run_dir / "evals.csv")["step"]
    np.testing.assert_allclose(
        evals.y, csv_columns(trained.run_dir / "evals.csv")["mean_return"], rtol=1e-12
    )
    with pytest.raises(api.ConfigError, match="--metric must be train or eval"):
        api.load_curves(trained.run_dir, metric="loss")
