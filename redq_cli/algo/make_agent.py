"""`make_agent`: where an agent is built from its config, and the one place its update implementation is chosen.

    variant         variants.variant_of(cfg.algo): Algorithm 1 (REDQ, SAC, DroQ) or CrossQ
    implementation  UPDATE_IMPLEMENTATIONS[name], the name `--kernels` resolves to (kernels/__init__.py:
                    `auto` is fused wherever it supports the run; a plain resume keeps the one the
                    run's status.json records); their interface is below
    networks        build_networks, with the implementation's critic class

An update implementation is a class chosen once by name, here; agent.py's `AutogradUpdate` is the
reference one, kernels/fused_update.py's `FusedUpdate`, kernels/compiled_update.py's `WholeUpdate` and
kernels/sparse_dropout.py's `SparseDropoutUpdate` the others. Each has:

    name: str                      what ran, as status.json records it ("autograd", "fused")
    critic_class                   the CriticEnsemble (sub)class it needs; make_agent builds the
                                   critics (and so the targets) of that class
    __init__(self, agent)          once, after the agent's networks, temperature and optimizers exist
    update(self, batches)          ONE environment step's whole update: all G critic steps, the
                                   policy and alpha step(s); returns {"critic_loss", "mean_q",
                                   "policy_loss"} as tensors, never read back to the host (the
                                   trainer reads them every log_every steps)
                                   (AutogradUpdate's also takes `lap`, called as each part ends:
                                   bench/phases.py times the parts through it)
    action_distribution(self, obs) pi(.|s)'s mean and log std without gradient (acting)
    describe(self, choice) -> str  the update path in words (status.json's agent.update_path)

A new implementation subclasses AutogradUpdate or writes these five members and adds its class to
UPDATE_IMPLEMENTATIONS below (and its name to kernels/__init__.py's IMPLEMENTATIONS); it must leave the
agent's state (its networks' and optimizers' state_dicts, log_alpha, critic_steps) as AutogradUpdate
would, so checkpoints stay exchangeable.

It sits above agent.py, variants.py and kernels/ and is imported by the trainer, `redq bench` and the bench/
scripts; analysis/policy.py uses `build_networks` alone to play a saved policy.
"""

from __future__ import annotations

from typing import Optional

import torch

from redq_cli.algo.agent import Agent, AutogradUpdate
from redq_cli.algo.batch_renorm import RenormSettings
from redq_cli.algo.config import RunConfig
from redq_cli.algo.kernels import resolve_kernels
from redq_cli.algo.kernels.compiled_update import WholeUpdate
from redq_cli.algo.kernels.fused_update import FusedUpdate
from redq_cli.algo.kernels.sparse_dropout import SparseDropoutUpdate
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy
from redq_cli.algo.variants import variant_of

# What `--kernels` resolves to (KernelChoice.ran) -> the implementation of one environment step's update.
UPDATE_IMPLEMENTATIONS = {cls.name: cls for cls in (AutogradUpdate, FusedUpdate, WholeUpdate, SparseDropoutUpdate)}


def build_networks(cfg: RunConfig, obs_dim: int, act_dim: int,
                   critic_class: type = CriticEnsemble) -> tuple[TanhGaussianPolicy, CriticEnsemble]:
    """The policy and the critic ensemble a run's config describes (training and `redq eval` alike)."""
    renorm = RenormSettings(warmup=cfg.renorm_warmup) if cfg.batch_renorm else None
    policy = TanhGaussianPolicy(obs_dim, act_dim, cfg.policy_hidden, renorm=renorm)
    critics = critic_class(cfg.n_critics, obs_dim, act_dim, cfg.critic_hidden, dropout=cfg.dropout,
                           layer_norm=cfg.layer_norm, renorm=renorm)
    return policy, critics


def make_agent(cfg: RunConfig, obs_dim: int, act_dim: int, device: torch.device,
               recorded_kernels: Optional[str] = None) -> Agent:
    """The agent `cfg` describes, its update on the implementation `cfg.kernels` resolves to (or, given by a
    plain resume, `recorded_kernels`: the one the run's status.json says it ran on, where it still can)."""
    variant = variant_of(cfg.algo)
    if cfg.algo == "crossq" and not cfg.batch_renorm:
        raise ValueError("CrossQ needs batch-renormalized networks (cfg.batch_renorm)")
    choice = resolve_kernels(cfg, recorded_kernels)
    implementation = UPDATE_IMPLEMENTATIONS[choice.ran]
    policy, critics = build_networks(cfg, obs_dim, act_dim, critic_class=implementation.critic_class)
    return Agent(cfg, variant, policy, critics, implementation, choice, device)
