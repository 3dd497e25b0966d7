"""The agent and the REDQ update (Algorithm 1, lines 5-12), which with N=M=2, G=1 is SAC.

One environment step triggers `agent.update(batches)`:

    a~' ~ pi(.|s') for the s' of all G minibatches         # (line 8's sample; pi is fixed during lines 5-11)
    for each of the G minibatches:                         # line 5-6
        M = random subset of M distinct critic indices     # line 7
        y = r + gamma (1 - terminated) (min_{i in M} Q_targ_i(s', a~') - alpha log pi(a~'|s'))   # line 8
        critic step on sum_i MSE(Q_i(s, a), y)             # lines 9-10
        polyak all target critics                          # line 11
    policy step on mean_i Q_i(s, a~) - alpha log pi(a~|s)  # line 12, after the G critic steps (the
    alpha step (if learned)                                #   paper's order), on the last minibatch

CrossQ runs the same update with the parts algo/variants.py lists changed
(no targets, one joint critic pass, min in the actor loss, its alpha loss,
a policy delay counted over the run). All randomness (subset draws, action
noise, dropout) comes from torch's global generator, whose state the
checkpoint store saves.

An update implementation is a class chosen once by name where the agent is built
(make_agent.py, whose docstring gives the interface every one provides); this
module's `AutogradUpdate` is the reference one.
"""

from __future__ import annotations

import contextlib
import copy
from dataclasses import dataclass
from typing import Callable, Optional

import torch

from redq_cli.algo.batch_renorm import renorm_phase
from redq_cli.algo.buffer import Batch
from redq_cli.algo.config import RunConfig
from redq_cli.algo.kernels import KernelChoice
from redq_cli.algo.kernels.speed import adam_options, compiled
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy, sample_squashed_gaussian
from redq_cli.algo.variants import Variant


def untimed(phase: str) -> None:
    """The default `lap` of an update: no clock to read."""


@dataclass
class NextActions:
    """a~' ~ pi(.|s') for one minibatch's next observations, and log pi(a~'|s') (fp32)."""

    action: torch.Tensor
    log_prob: torch.Tensor


def load_policy_and_critics(policy: TanhGaussianPolicy, critics: CriticEnsemble, state: dict) -> torch.Tensor:
    """Fill `policy` and the online `critics` from an `Agent.state_dict()` (a checkpoint's agent state); its log alpha.

    The one reader of the layout `Agent.state_dict` writes, for training's resume and for playing a saved
    policy (analysis/policy.py). KeyError, TypeError or RuntimeError when the state does not hold them.
    """
    policy.load_state_dict(state["policy"])
    critics.load_state_dict(state["critic_ensemble"])
    return torch.as_tensor(state["log_alpha"])


class Agent:
    """Policy, critic ensemble, target critics, temperature, optimizers, and the update implementation."""

    def __init__(self, cfg: RunConfig, variant: Variant, policy: TanhGaussianPolicy, critics: CriticEnsemble,
                 implementation: type, kernel_choice: KernelChoice, device: torch.device) -> None:
        self.cfg, self.variant, self.device = cfg, variant, device
        self.policy, self.critic_ensemble = policy.to(device), critics.to(device)
        # phi_targ_i <- phi_i (line 1); CrossQ has none (its joint pass's next-state half is the bootstrap).
        self.target_ensemble = copy.deepcopy(self.critic_ensemble).requires_grad_(False) \
            if variant.target_networks else None
        self.log_alpha = torch.zeros((), device=device, requires_grad=cfg.alpha_auto)
        self.target_entropy = -float(policy.mean.out_features)  # -|A|
        adam = dict(lr=cfg.lr, betas=cfg.adam_betas, **adam_options(device))
        self.policy_optimizer = torch.optim.Adam(self.policy.parameters(), **adam)
        self.critic_optimizer = torch.optim.Adam(self.critic_ensemble.parameters(), **adam)
        # alpha's Adam keeps torch's default betas (CrossQ's authors set beta1 = 0.5 for policy and critics only).
        self.alpha_optimizer = (torch.optim.Adam([self.log_alpha], lr=cfg.lr, **adam_options(device))
                                if cfg.alpha_auto else None)
        if cfg.alpha is not None:
            with torch.no_grad():
                self.log_alpha.fill_(float(torch.log(torch.tensor(cfg.alpha))))
        if variant.eval_mode_at_rest:
            self.policy.eval()
            self.critic_ensemble.eval()
        self.critic_steps = 0  # over the whole run: a delayed policy counts these (checkpointed then)
        self.last_policy_loss = torch.full((), float("nan"), device=device)
        self.kernel_choice = kernel_choice
        self.implementation = implementation(self)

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
        mean, log_std = self.implementation.action_distribution(obs_t)
        action = torch.tanh(mean) if deterministic else sample_squashed_gaussian(mean, log_std).action
        return action.squeeze(0).cpu().numpy()

    def update(self, batches: list[Batch]) -> dict[str, torch.Tensor]:
        """One environment step's update (the module docstring), on the chosen implementation."""
        return self.implementation.update(batches)

    @property
    def update_path(self) -> str:
        """Which implementation the update runs on, in words (recorded in checkpoints and status.json)."""
        return self.implementation.describe(self.kernel_choice)

    def summary(self) -> dict:
        """What a run records about its agent beyond config.json: the implementation that ran, and why."""
        summary = {"update_path": self.update_path, "kernels": self.kernel_choice.record()}
        if self.variant.delayed_policy:
            summary.update(critic_steps=self.critic_steps, policy_steps=self.critic_steps // self.cfg.policy_delay)
        if self.critic_ensemble.batch_renorm:
            summary["batch_renorm"] = {"critics": renorm_phase(self.critic_ensemble),
                                       "policy": renorm_phase(self.policy)}
        return summary

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        # Batch-renorm running statistics and call counters are buffers inside the two networks' states.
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
        if self.variant.delayed_policy:
            state.update(critic_steps=torch.tensor(self.critic_steps),
                         last_policy_loss=self.last_policy_loss.detach().clone())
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
        if self.variant.delayed_policy:
            self.critic_steps = int(state["critic_steps"])
            self.last_policy_loss = state["last_policy_loss"].to(self.device)


def soft_target(batch: Batch, next_q: torch.Tensor, next_actions: NextActions, alpha: torch.Tensor,
                gamma: float) -> torch.Tensor:
    """y = r + gamma (1 - terminated) (min over next_q's critics - alpha log pi(a~'|s')) (line 8); no gradient."""
    soft_value = next_q.min(dim=0).values - alpha * next_actions.log_prob
    return batch.rew + gamma * (1.0 - batch.terminated) * soft_value


def critic_loss(q: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum over the N critics of each critic's MSE to the shared target (line 10), and the mean Q."""
    return ((q - target.unsqueeze(0)) ** 2).mean(dim=1).sum(), q.detach().mean()


class AutogradUpdate:
    """The reference implementation: plain autograd over the batched ensemble of nets.py.

    The N critics are one module with stacked parameters and one Adam, polyak is one foreach lerp, the G
    minibatches' next actions come from one policy pass, and nothing here reads a value back to the host.
    With --compile the two differentiable functions (critic objective, policy loss) run through
    torch.compile (kernels/speed.py).
    """

    name = "autograd"
    critic_class = CriticEnsemble

    def __init__(self, agent: Agent) -> None:
        self.agent, self.cfg, self.variant = agent, agent.cfg, agent.variant
        self._online_params = list(agent.critic_ensemble.parameters())
        self._target_params = list(agent.target_ensemble.parameters()) if agent.target_ensemble is not None else []
        self.critic_objective = self.critic_objective_eager
        self.policy_loss = self.policy_loss_eager
        if self.cfg.compile:
            self.critic_objective = compiled(self.critic_objective_eager, agent.device)
            self.policy_loss = compiled(self.policy_loss_eager, agent.device)

    def update(self, batches: list[Batch], lap: Callable[[str], None] = untimed) -> dict[str, torch.Tensor]:
        """G critic steps; the policy and alpha step after the last (or, CrossQ, every policy_delay-th).

        `lap(phase)` is called as each part ends (bench/phases.py reads a clock there; by default nothing).
        """
        agent, delayed = self.agent, self.variant.delayed_policy
        # With the policy fixed during the G critic steps, all next actions come from one policy pass.
        up_front = None if delayed else self.sample_next_actions(batches)
        lap("next actions")
        for g, batch in enumerate(batches):
            next_actions = self.sample_next_actions([batch])[0] if delayed else up_front[g]
            critic_loss, mean_q = self.critic_step(batch, next_actions, lap)
            due = agent.critic_steps % self.cfg.policy_delay == 0 if delayed else g == len(batches) - 1
            if due:
                agent.last_policy_loss = self.policy_and_alpha_step(batch.obs)
                lap("policy + alpha")
        return {"critic_loss": critic_loss, "mean_q": mean_q, "policy_loss": agent.last_policy_loss}

    @torch.no_grad()
    def sample_next_actions(self, batches: list[Batch]) -> list[NextActions]:
        """a~' ~ pi(.|s') and log pi(a~'|s') for every minibatch given, in one policy pass.

        The policy (and alpha) change only after the G critic steps, so sampling all G minibatches' next
        actions up front draws from the same distribution as sampling each inside its critic step, in one
        large matrix product instead of G small ones.
        """
        next_obs = torch.cat([batch.next_obs for batch in batches])
        with self.agent.autocast():
            action, log_prob = sample_squashed_gaussian(*self.action_distribution(next_obs))
        chunks = zip(action.chunk(len(batches)), log_prob.float().chunk(len(batches)))
        return [NextActions(a, lp) for a, lp in chunks]

    def sample_target_subset(self) -> torch.Tensor:
        """M distinct indices drawn uniformly from {0..N-1} (line 7)."""
        return torch.randperm(self.cfg.n_critics, device=self.agent.device)[: self.cfg.m_subset]

    def target_members(self) -> Optional[torch.Tensor]:
        """The target critics of one critic step: a fresh subset (line 7); None for all of them."""
        if not self.variant.target_networks:
            return None  # CrossQ: the joint pass evaluates every online critic
        members = self.sample_target_subset()
        # With M = N the subset is every critic and the min ignores their order: skip picking their weights.
        return None if members.shape[0] == self.cfg.n_critics else members

    def critic_step(self, batch: Batch, next_actions: NextActions,
                    lap: Callable[[str], None] = untimed) -> tuple[torch.Tensor, torch.Tensor]:
        """Lines 7-11: the subset, the target, one Adam step on the critic loss, polyak (`lap`: as update's)."""
        agent = self.agent
        with self.variant.critic_step_mode(agent):
            loss, mean_q = self.critic_objective(batch, self.target_members(), next_actions)
        lap("target + critic forward")
        agent.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        lap("critic backward")
        agent.critic_optimizer.step()
        lap("adam")
        if self._target_params:
            self.polyak_update()
        agent.critic_steps += 1
        lap("polyak")
        return loss.detach(), mean_q

    def critic_objective_eager(self, batch: Batch, members: Optional[torch.Tensor], next_actions: NextActions):
        """Lines 8-10 as one differentiable function (the unit --compile compiles): the loss and mean Q."""
        q, next_q = self.variant.critic_values(self.agent, batch, members, next_actions)
        return critic_loss(q, soft_target(batch, next_q, next_actions, self.agent.alpha, self.cfg.gamma))

    @torch.no_grad()
    def polyak_update(self) -> None:
        """phi_targ <- rho phi_targ + (1 - rho) phi, all critics in one fused op (line 11)."""
        torch._foreach_lerp_(self._target_params, self._online_params, self.cfg.tau)

    def policy_and_alpha_step(self, obs: torch.Tensor) -> torch.Tensor:
        """Line 12 and the temperature: one Adam step each; the policy loss."""
        agent = self.agent
        with self.variant.policy_step_mode(agent):
            agent.policy_optimizer.zero_grad(set_to_none=True)
            loss, log_prob = self.policy_gradient(obs)
            if agent.alpha_optimizer is not None:
                # log pi is detached here and alpha in the policy loss: each gets its own loss's gradient.
                agent.alpha_optimizer.zero_grad(set_to_none=True)
                self.variant.alpha_loss(agent.log_alpha, log_prob, agent.target_entropy).backward()
            agent.policy_optimizer.step()
            if agent.alpha_optimizer is not None:
                agent.alpha_optimizer.step()
        return loss

    def policy_loss_eager(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-(the critics' Q(s, a~), mean or min, - alpha log pi(a~|s)) (line 12), and log pi detached."""
        agent = self.agent
        with agent.autocast():
            action, log_prob = agent.policy.sample(obs)
            # The critics receive no gradient from the policy objective.
            q = self.variant.actor_q(agent.critic_ensemble(obs, action, detach_params=True).float())
        log_prob = log_prob.float()
        return (agent.alpha * log_prob - q).mean(), log_prob.detach()

    def policy_gradient(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The policy loss and log pi(a~|s), with the loss's gradient accumulated into the policy's .grad."""
        loss, log_prob = self.policy_loss(obs)
        loss.backward()
        return loss.detach(), log_prob

    def action_distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """pi(.|s)'s mean and log std where no gradient is needed: acting and the targets' next actions."""
        return self.agent.policy.distribution(obs)

    def describe(self, choice: KernelChoice) -> str:
        return f"autograd: {choice.why}" + ("; torch.compile" if self.cfg.compile else "")
