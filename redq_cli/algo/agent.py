"""The agent: policy, critic ensemble, target critics, temperature and optimizers, and its update.

The update itself is one file per algorithm, updates/redq.py (SAC, REDQ, DroQ) and
updates/crossq.py, read top to bottom; `Agent.update` runs it on the parts its implementation
(`--kernels`) gives, chosen once by name where the agent is built (make_agent.py). All randomness
(subset draws, action noise, dropout) comes from torch's global generator, which checkpoints save.
"""

from __future__ import annotations

import contextlib
import copy
from types import ModuleType

import torch

from redq_cli.algo.batch_renorm import renorm_phase
from redq_cli.algo.buffer import Batch
from redq_cli.algo.config import RunConfig
from redq_cli.algo.kernel_choice import KernelChoice
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy, sample_squashed_gaussian
from redq_cli.algo.updates.parts import Implementation


def load_policy_and_critics(
    policy: TanhGaussianPolicy, critics: CriticEnsemble, state: dict
) -> torch.Tensor:
    """Fill `policy` and the online `critics` from an `Agent.state_dict()` (a checkpoint's agent
    state); its log alpha.

    The one reader of the layout `Agent.state_dict` writes, for training's resume and for playing a
    saved policy (analysis/policy.py). KeyError, TypeError or RuntimeError when the state lacks
    them.
    """
    policy.load_state_dict(state["policy"])
    critics.load_state_dict(state["critic_ensemble"])
    return torch.as_tensor(state["log_alpha"])


def adam_options(device: torch.device) -> dict:
    """Keyword arguments for torch.optim.Adam: fused Adam (one kernel per stacked parameter
    tensor) where this torch has it (CPU needs torch >= 2.4), else the multi-tensor `foreach`
    one."""
    major, minor = (int(part) for part in torch.__version__.split(".")[:2])
    if device.type == "cuda" or (device.type == "cpu" and (major, minor) >= (2, 4)):
        return {"fused": True}
    return {"foreach": True}


class Agent:
    """Policy, critic ensemble, target critics, temperature, optimizers, and the update."""

    def __init__(
        self,
        cfg: RunConfig,
        algorithm: ModuleType,
        policy: TanhGaussianPolicy,
        critics: CriticEnsemble,
        implementation: Implementation,
        kernel_choice: KernelChoice,
        device: torch.device,
    ) -> None:
        """`algorithm`: updates/redq.py or crossq.py; `implementation`: what --kernels chose."""
        self.cfg, self.algorithm, self.device = cfg, algorithm, device
        self.policy, self.critic_ensemble = policy.to(device), critics.to(device)
        crossq = cfg.algo == "crossq"
        # phi_targ,i <- phi_i (Algorithm 1, line 1). CrossQ has none: its joint pass bootstraps.
        self.target_ensemble = (
            None if crossq else copy.deepcopy(self.critic_ensemble).requires_grad_(False)
        )
        self.critic_params = list(self.critic_ensemble.parameters())
        self.target_params = [] if crossq else list(self.target_ensemble.parameters())
        self.log_alpha = torch.zeros((), device=device, requires_grad=cfg.alpha_auto)
        self.target_entropy = -float(policy.mean.out_features)  # -|A|
        adam = dict(lr=cfg.lr, betas=cfg.adam_betas, **adam_options(device))
        self.policy_optimizer = torch.optim.Adam(self.policy.parameters(), **adam)
        self.critic_optimizer = torch.optim.Adam(self.critic_ensemble.parameters(), **adam)
        # alpha's Adam keeps torch's default betas (CrossQ's authors set beta1 = 0.5 for the nets).
        self.alpha_optimizer = (
            torch.optim.Adam([self.log_alpha], lr=cfg.lr, **adam_options(device))
            if cfg.alpha_auto
            else None
        )
        if cfg.alpha is not None:
            with torch.no_grad():
                self.log_alpha.fill_(float(torch.log(torch.tensor(cfg.alpha))))
        # CrossQ's networks rest in eval mode (running statistics); its update trains each in its
        # own step.
        self.policy_delayed = crossq
        if crossq:
            self.policy.eval()
            self.critic_ensemble.eval()
        self.critic_steps = 0  # over the run: a delayed policy counts them (checkpointed then)
        self.last_policy_loss = torch.full((), float("nan"), device=device)
        self.kernel_choice, self.implementation = kernel_choice, implementation
        self.parts = implementation.parts(self, algorithm)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def autocast(self):
        """bf16 autocast for the matrix products when asked for; fp32 master weights and losses."""
        if self.cfg.precision == "bf16":
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    @torch.no_grad()
    def act(self, obs, deterministic: bool = False):
        """One action in [-1, 1] for a single observation (numpy in, numpy out)."""
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
        mean, log_std = self.parts.distribution(self.policy, obs_t)
        if deterministic:
            action = torch.tanh(mean)
        else:
            action = sample_squashed_gaussian(mean, log_std).action
        return action.squeeze(0).cpu().numpy()

    def update(self, batches: list[Batch]) -> dict[str, torch.Tensor]:
        """One environment step's update: the algorithm's, on the parts its implementation gives."""
        return self.algorithm.update(self, batches, self.parts)

    @property
    def update_path(self) -> str:
        """Which implementation the update runs on, in words (in checkpoints and status.json)."""
        return self.implementation.describe(self.cfg, self.kernel_choice)

    def summary(self) -> dict:
        """What a run records of its agent beyond config.json: the implementation that ran, why."""
        summary = {"update_path": self.update_path, "kernels": self.kernel_choice.record()}
        if self.policy_delayed:
            summary.update(
                critic_steps=self.critic_steps,
                policy_steps=self.critic_steps // self.cfg.policy_delay,
            )
        if self.critic_ensemble.batch_renorm:
            summary["batch_renorm"] = {
                "critics": renorm_phase(self.critic_ensemble),
                "policy": renorm_phase(self.policy),
            }
        return summary

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        # Batch-renorm running statistics and call counters are buffers in the two networks' states.
        state = {
            "policy": self.policy.state_dict(),
            "critic_ensemble": self.critic_ensemble.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "policy_optimizer": self.policy_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
        }
        if self.target_ensemble is not None:
            state["target_ensemble"] = self.target_ensemble.state_dict()
        if self.alpha_optimizer is not None:
            state["alpha_optimizer"] = self.alpha_optimizer.state_dict()
        if self.policy_delayed:
            state.update(
                critic_steps=torch.tensor(self.critic_steps),
                last_policy_loss=self.last_policy_loss.detach().clone(),
            )
        return state

    def load_state_dict(self, state: dict) -> None:
        log_alpha = load_policy_and_critics(self.policy, self.critic_ensemble, state)
        if self.target_ensemble is not None:
            self.target_ensemble.load_state_dict(state["target_ensemble"])
        with torch.no_grad():
            self.log_alpha.copy_(log_alpha)
        self.policy_optimizer.load_state_dict(state["policy_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        if self.policy_delayed:
            self.critic_steps = int(state["critic_steps"])
            self.last_policy_loss = state["last_policy_loss"].to(self.device)
