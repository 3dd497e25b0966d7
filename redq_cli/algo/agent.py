"""The REDQ update (Algorithm 1, lines 6-12), which with N=M=2, G=1 is SAC.

One environment step triggers `update(batches)`:

    a~' ~ pi(.|s') for the s' of all G minibatches         # (line 8's sample; pi is fixed during lines 5-11)
    for each of the G minibatches:                         # line 5-6
        M = random subset of M distinct critic indices     # line 7
        y = r + gamma (1 - terminated) (min_{i in M} Q_targ_i(s', a~') - alpha log pi(a~'|s'))   # line 8
        critic step on sum_i MSE(Q_i(s, a), y)             # lines 9-10
        polyak all target critics                          # line 11
    policy step on mean_i Q_i(s, a~) - alpha log pi(a~|s)  # line 12
    alpha step (if learned)

All randomness (subset draws, action noise, dropout) comes from torch's global
generator, whose state the checkpoint store saves.

This is the reference implementation: plain autograd over the batched
ensemble of nets.py. The N critics are one module with stacked parameters
and one Adam, polyak is one foreach lerp, the G minibatches' next actions
come from one policy pass, and nothing here reads a value back to the host
(the trainer reads the returned scalars every log_every steps).

The hand-written kernels are a second implementation of the same update
(algo/kernels/): `choose_kernels`, called once at the end of `__init__`,
replaces `critic_objective`, `policy_loss`, `policy_gradient` or
`action_distribution` on the instance (and re-classes the critic ensembles)
as `--kernels` and `--compile` resolve, and returns what it chose, which the
run records (`summary`). Speed facts live there.
"""

from __future__ import annotations

import contextlib
import copy
from dataclasses import dataclass

import torch

from redq_cli.algo.batch_renorm import RenormSettings
from redq_cli.algo.config import RunConfig
from redq_cli.algo.kernels.speed import adam_options
from redq_cli.algo.kernels.switch import choose_kernels, describe_update_path
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy, sample_squashed_gaussian


@dataclass
class Batch:
    """A minibatch of transitions; every tensor has leading shape [B]."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor  # 1.0 where the episode ended in a terminal state (not a time limit)


@dataclass
class NextActions:
    """a~' ~ pi(.|s') for one minibatch's next observations, and log pi(a~'|s') (fp32)."""

    action: torch.Tensor
    log_prob: torch.Tensor


def build_networks(cfg: RunConfig, obs_dim: int, act_dim: int) -> tuple[TanhGaussianPolicy, CriticEnsemble]:
    """The policy and the critic ensemble a run's config describes (training and `redq eval` alike)."""
    renorm = RenormSettings(warmup=cfg.renorm_warmup) if cfg.batch_renorm else None
    policy = TanhGaussianPolicy(obs_dim, act_dim, cfg.policy_hidden, renorm=renorm)
    critics = CriticEnsemble(cfg.n_critics, obs_dim, act_dim, cfg.critic_hidden, dropout=cfg.dropout,
                             layer_norm=cfg.layer_norm, renorm=renorm)
    return policy, critics


def load_policy_and_critics(policy: TanhGaussianPolicy, critics: CriticEnsemble, state: dict) -> torch.Tensor:
    """Fill `policy` and the online `critics` from an `Agent.state_dict()` (a checkpoint's agent state); its log alpha.

    The one reader of the layout `Agent.state_dict` writes, for training's resume and for playing a saved
    policy (analysis/policy.py). KeyError, TypeError or RuntimeError when the state does not hold them.
    """
    policy.load_state_dict(state["policy"])
    critics.load_state_dict(state["critic_ensemble"])
    return torch.as_tensor(state["log_alpha"])


def make_agent(cfg: RunConfig, obs_dim: int, act_dim: int, device: torch.device) -> "Agent":
    """The agent class of `cfg.algo`: CrossQ's own update (crossq.py), else Algorithm 1 (REDQ, SAC, DroQ)."""
    if cfg.algo == "crossq":
        from redq_cli.algo.crossq import CrossQAgent  # a cycle: crossq.py subclasses this module's Agent

        return CrossQAgent(cfg, obs_dim, act_dim, device)
    return Agent(cfg, obs_dim, act_dim, device)


class Agent:
    """Policy, critic ensemble, target critics, temperature and their optimizers."""

    def __init__(self, cfg: RunConfig, obs_dim: int, act_dim: int, device: torch.device) -> None:
        self.cfg = cfg
        self.device = device
        policy, critics = build_networks(cfg, obs_dim, act_dim)
        self.policy, self.critic_ensemble = policy.to(device), critics.to(device)
        self.target_ensemble = self.make_target_ensemble()
        self.log_alpha = torch.zeros((), device=device, requires_grad=cfg.alpha_auto)
        self.target_entropy = -float(act_dim)
        adam = dict(lr=cfg.lr, betas=cfg.adam_betas, **adam_options(device))
        self.policy_optimizer = torch.optim.Adam(self.policy.parameters(), **adam)
        self.critic_optimizer = torch.optim.Adam(self.critic_ensemble.parameters(), **adam)
        # alpha's Adam keeps torch's default betas (CrossQ's authors set beta1 = 0.5 for policy and critics only).
        self.alpha_optimizer = (torch.optim.Adam([self.log_alpha], lr=cfg.lr, **adam_options(device))
                                if cfg.alpha_auto else None)
        if cfg.alpha is not None:
            with torch.no_grad():
                self.log_alpha.fill_(float(torch.log(torch.tensor(cfg.alpha))))
        # The implementation of the update, chosen once (kernels/switch.py): --kernels fused and --compile
        # may replace methods below on this instance.
        self.kernels = choose_kernels(cfg, self)

    def make_target_ensemble(self) -> CriticEnsemble:
        """phi_targ_i <- phi_i (line 1); polyak-averaged after every critic step."""
        target = copy.deepcopy(self.critic_ensemble)
        target.requires_grad_(False)
        self._online_params = list(self.critic_ensemble.parameters())
        self._target_params = list(target.parameters())
        return target

    @property
    def update_path(self) -> str:
        """Which implementation the update runs on, in words (recorded in checkpoints and status.json)."""
        return describe_update_path(self.kernels, self.cfg)

    def summary(self) -> dict:
        """What a run records about its agent beyond config.json: the implementation that ran, and why."""
        return {"update_path": self.update_path, "kernels": self.kernels.record()}

    # ------------------------------------------------------------------ helpers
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
        mean, log_std = self.action_distribution(obs_t)
        action = torch.tanh(mean) if deterministic else sample_squashed_gaussian(mean, log_std).action
        return action.squeeze(0).cpu().numpy()

    def action_distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """pi(.|s)'s mean and log std where no gradient is needed: acting and the targets' next actions."""
        return self.policy.distribution(obs)

    # ------------------------------------------------------------------ Algorithm 1
    def sample_target_subset(self) -> torch.Tensor:
        """M distinct indices drawn uniformly from {0..N-1} (line 7)."""
        return torch.randperm(self.cfg.n_critics, device=self.device)[: self.cfg.m_subset]

    @torch.no_grad()
    def sample_next_actions(self, batches: list[Batch]) -> list[NextActions]:
        """a~' ~ pi(.|s') and log pi(a~'|s') for every minibatch, in one policy pass.

        The policy (and alpha) change only after the G critic steps, so sampling
        all G minibatches' next actions up front draws from the same
        distribution as sampling each inside its critic step, in one large
        matrix product instead of G small ones.
        """
        next_obs = torch.cat([batch.next_obs for batch in batches])
        with self.autocast():
            action, log_prob, *_ = sample_squashed_gaussian(*self.action_distribution(next_obs))
        chunks = zip(action.chunk(len(batches)), log_prob.float().chunk(len(batches)))
        return [NextActions(a, lp) for a, lp in chunks]

    @torch.no_grad()
    def compute_target(self, batch: Batch, members: torch.Tensor, next_actions: NextActions) -> torch.Tensor:
        """y = r + gamma (1 - terminated) (min over the M target critics - alpha log pi) (line 8)."""
        # With M = N the subset is every critic and the min ignores their order: skip picking their weights.
        subset = None if members.shape[0] == self.cfg.n_critics else members
        with self.autocast():
            next_q = self.target_ensemble(batch.next_obs, next_actions.action, members=subset)
        target_min_over_subset = next_q.float().min(dim=0).values
        soft_value = target_min_over_subset - self.alpha * next_actions.log_prob
        return batch.rew + self.cfg.gamma * (1.0 - batch.terminated) * soft_value

    def critic_loss(self, batch: Batch, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sum over the N critics of each critic's MSE to the shared target (line 10)."""
        with self.autocast():
            q = self.critic_ensemble(batch.obs, batch.act)  # [N, B]
        q = q.float()
        loss = ((q - target.unsqueeze(0)) ** 2).mean(dim=1).sum()
        return loss, q.detach().mean()

    def critic_objective(self, batch: Batch, members: torch.Tensor,
                         next_actions: NextActions) -> tuple[torch.Tensor, torch.Tensor]:
        """Lines 8-10 as one differentiable function (the unit --compile compiles)."""
        target = self.compute_target(batch, members, next_actions)
        return self.critic_loss(batch, target)

    def update_critics(self, batch: Batch, next_actions: NextActions) -> tuple[torch.Tensor, torch.Tensor]:
        members = self.sample_target_subset()
        loss, mean_q = self.critic_objective(batch, members, next_actions)
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_optimizer.step()
        self.polyak_update()
        return loss.detach(), mean_q

    @torch.no_grad()
    def polyak_update(self) -> None:
        """phi_targ <- rho phi_targ + (1 - rho) phi, all critics in one fused op (line 11)."""
        torch._foreach_lerp_(self._target_params, self._online_params, self.cfg.tau)

    def policy_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-(mean over all N critics of Q(s, a~) - alpha log pi(a~|s)) (line 12)."""
        with self.autocast():
            action, log_prob = self.policy.sample(obs)
            # The critics receive no gradient from the policy objective.
            q_mean = self.critic_ensemble(obs, action, detach_params=True).float().mean(dim=0)
        log_prob = log_prob.float()
        return (self.alpha * log_prob - q_mean).mean(), log_prob.detach()

    def policy_gradient(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The policy loss and log pi(a~|s), with the loss's gradient accumulated into the policy's .grad."""
        loss, log_prob = self.policy_loss(obs)
        loss.backward()
        return loss.detach(), log_prob

    def update_policy_and_alpha(self, obs: torch.Tensor) -> torch.Tensor:
        self.policy_optimizer.zero_grad(set_to_none=True)
        loss, log_prob = self.policy_gradient(obs)
        if self.alpha_optimizer is not None:
            # log pi is detached here and alpha is detached in the policy loss: each gets its own loss's gradient.
            self.alpha_optimizer.zero_grad(set_to_none=True)
            self.alpha_loss(log_prob).backward()
        self.policy_optimizer.step()
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.step()
        return loss

    def alpha_loss(self, log_prob: torch.Tensor) -> torch.Tensor:
        """-log alpha (log pi + target entropy): its gradient moves alpha towards the target entropy."""
        return -(self.log_alpha * (log_prob + self.target_entropy)).mean()

    def update(self, batches: list[Batch]) -> dict[str, torch.Tensor]:
        """G critic steps, then one policy (and alpha) step on the last minibatch."""
        for batch, next_actions in zip(batches, self.sample_next_actions(batches)):
            critic_loss, mean_q = self.update_critics(batch, next_actions)
        policy_loss = self.update_policy_and_alpha(batches[-1].obs)
        return {"critic_loss": critic_loss, "mean_q": mean_q, "policy_loss": policy_loss}

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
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
