"""Helpers more than one test module uses (conftest.py holds the `redq` runner and the shared run).

Test modules import these from here, never from one another: the ensemble's reference MLPs, a filled
replay buffer of the update tests' shapes, synthetic run folders for the plot and summary tests, and the
one-line-error and torch-free checks of the CLI tests.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import torch
from torch import nn

from redq_cli.algo.buffer import ReplayBuffer
from redq_cli.algo.config import RunConfig
from redq_cli.algo.nets import CriticEnsemble
from redq_cli.runs.folders import default_run_name

# Observation and action sizes of the update tests' agents and buffers.
OBS, ACT = 6, 2


def filled_buffer(seed=0, n=300) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(n, OBS, ACT)
    for _ in range(n):
        buf.add(rng.standard_normal(OBS), rng.uniform(-1, 1, ACT), rng.standard_normal(),
                rng.standard_normal(OBS), rng.random() < 0.05)
    return buf


def separate_critics(ensemble: CriticEnsemble) -> list[nn.Sequential]:
    """N plain nn.Sequential MLPs carrying the ensemble's weights (the independent reference)."""
    critics = []
    for i in range(ensemble.n_critics):
        layers = []
        for layer, (w, b) in enumerate(zip(ensemble.weights, ensemble.biases)):
            linear = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                linear.weight.copy_(w[i].T)
                linear.bias.copy_(b[i, 0])
            layers.append(linear)
            if layer < len(ensemble.weights) - 1:
                if ensemble.layer_norm:
                    norm = nn.LayerNorm(w.shape[2])
                    with torch.no_grad():
                        norm.weight.copy_(ensemble.norm_weights[layer][i, 0])
                        norm.bias.copy_(ensemble.norm_biases[layer][i, 0])
                    layers.append(norm)
                layers.append(nn.ReLU())
        critics.append(nn.Sequential(*layers))
    return critics


def make_run(root: Path, name: str, returns, *, env_id="LunarLander-v3", algo="sac", alpha=0.05,
             exp_id=None, seed=0, ep_len=100, hours=1.0, evals=None, status=True) -> Path:
    """A run folder with known curves: episode i (1-based) ends at step i*ep_len with returns[i-1]."""
    run = root / name
    run.mkdir(parents=True)
    n = len(returns)
    exp_id = exp_id or f"{algo.upper()}_alpha{alpha:g}"
    (run / "config.json").write_text(json.dumps({"env_id": env_id, "experiment_id": exp_id, "algo": algo,
                                                 "alpha": alpha, "seed": seed, "steps": n * ep_len}))
    with open(run / "episodes.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "episode", "return", "length", "time_s"])
        for i, r in enumerate(returns, 1):
            w.writerow([i * ep_len, i, r, ep_len, hours * 3600 * i / n])
    with open(run / "evals.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "mean_return", "std_return", "episodes", "time_s"])
        for step, mean in evals or []:
            w.writerow([step, mean, 0.0, 5, hours * 3600 * step / (n * ep_len)])
    if status:
        (run / "status.json").write_text(json.dumps({"state": "finished", "step": n * ep_len,
                                                     "steps": n * ep_len, "train_time_s": hours * 3600}))
    return run


def one_line_error(code: int, err: str) -> None:
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err

TORCH_FREE = """
import contextlib, io, json, sys
from redq_cli.cli import main
with contextlib.redirect_stderr(io.StringIO()) as err, contextlib.redirect_stdout(io.StringIO()):
    code = main(sys.argv[1:])
print(json.dumps({"code": code, "torch": "torch" in sys.modules, "err": err.getvalue()}))
"""


def snapshot(agent) -> dict[str, torch.Tensor]:
    state = {f"policy.{k}": v.clone() for k, v in agent.policy.state_dict().items()}
    state.update({f"critics.{k}": v.clone() for k, v in agent.critic_ensemble.state_dict().items()})
    if agent.target_ensemble is not None:  # CrossQ has none
        state.update({f"targets.{k}": v.clone() for k, v in agent.target_ensemble.state_dict().items()})
    for name in ("critic_optimizer", "policy_optimizer"):
        for i, s in enumerate(getattr(agent, name).state_dict()["state"].values()):
            state.update({f"{name}.{i}.{k}": v.clone() for k, v in s.items()})
    return {**state, "log_alpha": agent.log_alpha.detach().clone()}


# ---------------------------------------------------------------------------- study records

def run_config(run: Path) -> RunConfig:
    return RunConfig.from_json(json.loads((run / "config.json").read_text()))


def sweep_name(run: Path) -> str:
    """The folder name a sweep gives this run's configuration."""
    return default_run_name(run_config(run))


def rolled_back(run: Path, step: int = 100) -> Path:
    """`run` rolled back to its checkpoint at `step` as an interrupted run (what a SIGTERM leaves)."""
    keep = f"step-{step:010d}"
    for later in (run / "checkpoints").glob("step-*"):
        if later.name != keep:
            shutil.rmtree(later)
    for pointer in ("latest", "best"):
        (run / "checkpoints" / pointer).write_text(keep)
    status = json.loads((run / "status.json").read_text())
    (run / "status.json").write_text(json.dumps({**status, "state": "interrupted", "step": step}))
    return run


def a_sweep(small_run: Path, where: Path, unfinished: bool = True) -> Path:
    """A sweep folder with the finished small run (named as a sweep names it) and an interrupted copy."""
    sweep = where / "runs"
    shutil.copytree(small_run, sweep / sweep_name(small_run), symlinks=True)
    if unfinished:
        rolled_back(Path(shutil.copytree(small_run, sweep / "unfinished", symlinks=True)))
    return sweep
