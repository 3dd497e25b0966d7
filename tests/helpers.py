"""Helpers more than one test module uses (conftest.py holds the `redq` runner and the shared run).

Test modules import these from here, never from one another: the ensemble's reference MLPs, a filled
replay buffer of the update tests' shapes, the test-size agents whose whole updates the
implementation tests compare, synthetic run folders for the plot and summary tests, and the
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
from redq_cli.algo.config import PRESETS, RunConfig, resolve_config
from redq_cli.algo.make_agent import make_agent
from redq_cli.algo.nets import CriticEnsemble
from redq_cli.runs.folders import default_run_name

# Observation and action sizes of the update tests' agents and buffers.
OBS, ACT = 6, 2


def filled_buffer(seed=0, n=300) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(n, OBS, ACT)
    for _ in range(n):
        buf.add(
            rng.standard_normal(OBS),
            rng.uniform(-1, 1, ACT),
            rng.standard_normal(),
            rng.standard_normal(OBS),
            rng.random() < 0.05,
        )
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


def make_run(
    root: Path,
    name: str,
    returns,
    *,
    env_id="LunarLander-v3",
    algo="sac",
    alpha=0.05,
    exp_id=None,
    seed=0,
    ep_len=100,
    hours=1.0,
    evals=None,
    status=True,
) -> Path:
    """A run folder with known curves: episode i (1-based) ends at step i*ep_len with
    returns[i-1]."""
    run = root / name
    run.mkdir(parents=True)
    n = len(returns)
    exp_id = exp_id or f"{algo.upper()}_alpha{alpha:g}"
    (run / "config.json").write_text(
        json.dumps(
            {
                "env_id": env_id,
                "experiment_id": exp_id,
                "algo": algo,
                "alpha": alpha,
                "seed": seed,
                "steps": n * ep_len,
            }
        )
    )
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
        (run / "status.json").write_text(
            json.dumps(
                {
                    "state": "finished",
                    "step": n * ep_len,
                    "steps": n * ep_len,
                    "train_time_s": hours * 3600,
                }
            )
        )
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


# --------------------------------------------------------------------------- whole updates compared


def small_config(preset: str, **overrides) -> RunConfig:
    """A preset at test size: at most 3 critics and 2 critic steps per update, its own M
    (capped at N)."""
    shape = PRESETS[preset]
    n = min(shape.n_critics, 3)
    base = dict(
        n_critics=n,
        m_subset=min(shape.m_subset, n),
        utd=min(shape.utd, 2),
        hidden=(32, 32),
        batch_size=64,
        start_steps=64,
    )
    return resolve_config(preset, **{**base, **overrides})


def updated_agent(
    cfg: RunConfig, updates: int, update=None, gradients: bool = False, seed: int = 0
):
    """The agent `cfg` builds from `seed`, after `updates` updates on the minibatches every caller
    draws alike, and after each update: its losses and `snapshot`
    (and, with `gradients`, every parameter's .grad).

    `update(agent)` gives the function to drive
    (default: `agent.update`, the implementation make_agent chose).
    """
    torch.manual_seed(seed)
    agent = make_agent(cfg, OBS, ACT, torch.device("cpu"))
    step = update(agent) if update is not None else agent.update
    buf, rng = filled_buffer(), np.random.default_rng(seed)
    history = []
    for _ in range(updates):
        out = step(buf.sample(rng, cfg.utd, cfg.batch_size, torch.device("cpu")))
        record = {**{k: v.detach().clone() for k, v in out.items()}, **snapshot(agent)}
        if gradients:
            record.update(
                {
                    f"grad.policy.{name}": p.grad.clone()
                    for name, p in agent.policy.named_parameters()
                }
            )
            record.update(
                {
                    f"grad.critics.{name}": p.grad.clone()
                    for name, p in agent.critic_ensemble.named_parameters()
                }
            )
        history.append(record)
    return agent, history


def assert_same_history(got: list[dict], expected: list[dict], **tol) -> None:
    """Two `updated_agent` histories agree key by key after every update (`tol`: assert_close's;
    none: equal, bit for bit), and the expected one learned (its policy moved). A NaN matches a NaN:
    CrossQ reports no policy loss before its first (delayed) policy step."""
    assert len(got) == len(expected) > 0
    tol = tol or dict(rtol=0.0, atol=0.0)
    for step, (g, e) in enumerate(zip(got, expected)):
        assert g.keys() == e.keys()
        for key in e:
            torch.testing.assert_close(
                g[key], e[key], **tol, equal_nan=True, msg=f"update {step}: {key}"
            )
    first, last = expected[0]["policy.mean.weight"], expected[-1]["policy.mean.weight"]
    assert len(expected) == 1 or not torch.equal(first, last)  # it learned


def snapshot(agent) -> dict[str, torch.Tensor]:
    """Every number an update changes: weights (policy, critics, targets), batch-renorm buffers,
    Adam state, log alpha."""
    state = {f"policy.{k}": v.clone() for k, v in agent.policy.state_dict().items()}
    state.update({f"critics.{k}": v.clone() for k, v in agent.critic_ensemble.state_dict().items()})
    if agent.target_ensemble is not None:  # CrossQ has none
        state.update(
            {f"targets.{k}": v.clone() for k, v in agent.target_ensemble.state_dict().items()}
        )
    for name in ("critic_optimizer", "policy_optimizer", "alpha_optimizer"):
        optimizer = getattr(agent, name)
        for i, s in enumerate(
            optimizer.state_dict()["state"].values() if optimizer is not None else ()
        ):
            state.update(
                {f"{name}.{i}.{k}": v.clone() for k, v in s.items()}
            )  # alpha's: empty before its first step
    return {
        **state,
        "log_alpha": agent.log_alpha.detach().clone(),
        "critic_steps": torch.tensor(agent.critic_steps),
    }


# --------------------------------------------------------------------------- study records


def run_config(run: Path) -> RunConfig:
    """The run's config.json as the tool reads a record (its record-only keys and migrations)."""
    from redq_cli.runs.config_format import config_from_record

    return config_from_record(json.loads((run / "config.json").read_text()))


def sweep_name(run: Path) -> str:
    """The folder name a sweep gives this run's configuration."""
    return default_run_name(run_config(run))


def rolled_back(run: Path, step: int = 100) -> Path:
    """`run` rolled back to its checkpoint at `step` as an interrupted run
    (what a SIGTERM leaves)."""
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
    """A sweep folder with the finished small run (named as a sweep names it) and an interrupted
    copy."""
    sweep = where / "runs"
    shutil.copytree(small_run, sweep / sweep_name(small_run), symlinks=True)
    if unfinished:
        rolled_back(Path(shutil.copytree(small_run, sweep / "unfinished", symlinks=True)))
    return sweep
