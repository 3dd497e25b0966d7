"""CrossQ (Bhatt et al., ICLR 2024): SAC without target networks, with Batch Renormalization.

The update, as the authors' code runs it (N = 2 critics, G = 1, policy delay 3; critics 1024 wide by
default here, 2048 in the paper: see docs/performance.md):

    for each of the G minibatches (s, a, r, s', terminated):
        a~' ~ pi(.|s'), log pi(a~'|s')          policy in eval mode (running statistics), no gradient
        q = Q_i([s; s'], [a; a~'])               ONE critic pass in training mode over both halves, so the
        q_now, q_next = split(q)                 batch statistics are those of the joint batch of 2B
        y = r + gamma (1 - terminated) (min_i q_next_i - alpha log pi(a~'|s'))     (q_next detached)
        critic step on sum_i MSE(q_now_i, y)
        every `policy_delay`-th critic step (counted over the whole run):
            policy step on  alpha log pi(a~|s) - min_i Q_i(s, a~),  a~ ~ pi(.|s) with the policy in
                            training mode and the critics in eval mode (and receiving no gradient)
            alpha step on   alpha (-mean log pi(a~|s) - target entropy)

There are no target networks: the target is bootstrapped from the online
critics' own next-state half. Acting, evaluations and rollouts run the policy
in eval mode, which is the mode both networks sit in between updates.

Details taken from the authors' code rather than the paper's text: the
actor loss takes the min over the critics (REDQ's mean stays REDQ's); the
temperature loss is alpha (not log alpha) times the entropy gap, stepped by
an Adam with the default betas (0.9, 0.999) at the shared learning rate
1e-3, while policy and critics use betas (0.5, 0.999); the policy step uses
the critic step's own minibatch. Where this code differs: critic loss
without the authors' factor 1/2 (Adam's step does not depend on a constant
factor of the loss, up to its epsilon), and torch's default initialisation
of the linear layers instead of Flax's (LeCun normal weights, zero biases).

Speed path: batch renormalization has no hand-written backward, so CrossQ
always runs on plain autograd (`update_path`), never on kernels/ensemble_mlp.py's
fused ensemble backward, kernels/policy_gradient.py's written-out policy gradient or
the sign-bit ReLU; the choice is made here, by class, and recorded.
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from torch import nn

from redq_cli.algo.agent import Agent, Batch, NextActions
from redq_cli.algo.batch_renorm import renorm_phase
from redq_cli.algo.kernels.speed import step_begin


@contextmanager
def training_mode(module: nn.Module):
    """Batch statistics (and running-statistics updates) inside; eval mode, the resting state, after."""
    module.train()
    try:
        yield
    finally:
        module.eval()


class CrossQAgent(Agent):
    """Two batch-renormalized critics without targets, a batch-renormalized policy, temperature, optimizers."""

    def __init__(self, cfg, obs_dim: int, act_dim: int, device: torch.device) -> None:
        super().__init__(cfg, obs_dim, act_dim, device)
        if self.critic_ensemble.is_plain_relu_mlp or self.policy_gradient_by_hand:
            raise ValueError("CrossQ needs batch-renormalized networks (cfg.batch_renorm)")
        self.policy.eval()
        self.critic_ensemble.eval()
        self.critic_steps = 0  # over the whole run: the policy delay counts these (checkpointed)
        self.last_policy_loss = torch.full((), float("nan"), device=device)

    def make_target_ensemble(self) -> None:
        return None  # no target networks: the joint pass's next-state half is the bootstrap

    @property
    def update_path(self) -> str:
        return "autograd (batch renormalization has no hand-written backward)" + (
            "; torch.compile" if self.cfg.compile else "")

    def summary(self) -> dict:
        return {**super().summary(), "critic_steps": self.critic_steps,
                "policy_steps": self.critic_steps // self.cfg.policy_delay,
                "batch_renorm": {"critics": renorm_phase(self.critic_ensemble), "policy": renorm_phase(self.policy)}}

    # ------------------------------------------------------------------ the update
    def critic_objective(self, batch: Batch, next_actions: NextActions) -> tuple[torch.Tensor, torch.Tensor]:
        """One joint pass over [s; s'], [a; a~'] (critics in training mode); the loss against the detached target."""
        with self.autocast():
            q = self.critic_ensemble(torch.cat([batch.obs, batch.next_obs]),
                                     torch.cat([batch.act, next_actions.action.to(batch.act.dtype)]))
        q_now, q_next = q.float().split(batch.obs.shape[0], dim=1)
        soft_value = q_next.detach().min(dim=0).values - self.alpha * next_actions.log_prob
        target = batch.rew + self.cfg.gamma * (1.0 - batch.terminated) * soft_value
        loss = ((q_now - target.unsqueeze(0)) ** 2).mean(dim=1).sum()
        return loss, q_now.detach().mean()

    def update_critics(self, batch: Batch, next_actions: NextActions) -> tuple[torch.Tensor, torch.Tensor]:
        step_begin(self.device)
        with training_mode(self.critic_ensemble):
            loss, mean_q = self._critic_objective(batch, next_actions)
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_optimizer.step()
        self.critic_steps += 1
        return loss.detach(), mean_q

    def policy_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """alpha log pi(a~|s) - min over the critics (eval mode, no gradient to them) of Q(s, a~)."""
        with self.autocast():
            action, log_prob = self.policy.sample(obs)
            q_min = self.critic_ensemble(obs, action, detach_params=True).float().min(dim=0).values
        log_prob = log_prob.float()
        return (self.alpha * log_prob - q_min).mean(), log_prob.detach()

    def alpha_loss(self, log_prob: torch.Tensor) -> torch.Tensor:
        """alpha (entropy - target entropy), entropy = -mean log pi: the authors' form (alpha, not log alpha)."""
        return self.log_alpha.exp() * (-log_prob.mean() - self.target_entropy)

    def update_policy_and_alpha(self, obs: torch.Tensor) -> torch.Tensor:
        with training_mode(self.policy):
            return super().update_policy_and_alpha(obs)

    def update(self, batches: list[Batch]) -> dict[str, torch.Tensor]:
        """G critic steps, each followed by a policy and alpha step when the run's critic-step count is a
        multiple of the policy delay."""
        for batch in batches:
            # Next actions per minibatch: with G > 1 the policy may change between two critic steps.
            next_actions = self.sample_next_actions([batch])[0]
            critic_loss, mean_q = self.update_critics(batch, next_actions)
            if self.critic_steps % self.cfg.policy_delay == 0:
                self.last_policy_loss = self.update_policy_and_alpha(batch.obs)
        return {"critic_loss": critic_loss.clone(), "mean_q": mean_q.clone(),
                "policy_loss": self.last_policy_loss.clone()}

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        # The batch-renorm running statistics and call counters are buffers inside the two networks' states.
        return {**super().state_dict(), "critic_steps": torch.tensor(self.critic_steps),
                "last_policy_loss": self.last_policy_loss.detach().clone()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.critic_steps = int(state["critic_steps"])
        self.last_policy_loss = state["last_policy_loss"].to(self.device)
