"""CrossQ (Bhatt et al., ICLR 2024): one environment step's update, as the authors' code runs it.

No target networks: one joint pass of the online critics over (s, a) and (s', a~'), whose batch
renormalization (batch_renorm.py) normalises both halves with the joint batch's statistics, gives
Q(s', a~') for the target. The policy and alpha step after every policy_delay-th critic step of the
run. Policy and critics rest in eval mode (running statistics): acting, the next actions and the
critics in the actor loss use them; each network is in training mode only inside its own step.
From the authors' code rather than the paper: the actor loss takes the min over the critics, and
alpha's loss is alpha (not log alpha) times the entropy gap. The loop around it: train/trainer.py.
"""

from __future__ import annotations

import torch

from redq_cli.algo.agent import Agent
from redq_cli.algo.buffer import Batch
from redq_cli.algo.updates.parts import NextActions, Parts, sample_next_actions, training_mode


def update(agent: Agent, batches: list[Batch], parts: Parts) -> dict[str, torch.Tensor]:
    """G critic steps (the preset's G is 1), the policy and alpha step at every policy_delay-th
    critic step of the run (the count is checkpointed), on that step's minibatch."""
    for batch in batches:
        # a~' ~ pi(.|s'), the policy in eval mode, per minibatch: the policy may step between two.
        (next_action,) = sample_next_actions(agent, [batch], parts.distribution)
        with training_mode(agent.critic_ensemble):  # the joint pass's batch statistics
            critic_loss, mean_q = parts.critic_step(agent, batch, next_action)
        agent.critic_steps += 1
        if agent.critic_steps % agent.cfg.policy_delay == 0:  # the policy delay (3)
            with training_mode(agent.policy):  # the critics stay in eval mode for the actor loss
                agent.last_policy_loss = parts.policy_step(agent, batch.obs)
    return {"critic_loss": critic_loss, "mean_q": mean_q, "policy_loss": agent.last_policy_loss}


def critic_loss(
    agent: Agent, batch: Batch, next_action: NextActions
) -> tuple[torch.Tensor, torch.Tensor]:
    """The target and the loss from one joint critic pass (what --compile compiles); mean Q."""
    # The joint pass: cat(s, s') and cat(a, a~') through the critics in training mode, so that batch
    # renormalization sees one batch of 2B, both halves normalised alike (the point of CrossQ: two
    # passes would normalise s and s' with different statistics). The second half, detached, is the
    # bootstrap: no target networks. All N critics together (renorm keeps statistics per critic).
    with agent.autocast():
        q = agent.critic_ensemble(
            torch.cat([batch.obs, batch.next_obs]),
            torch.cat([batch.act, next_action.action.to(batch.act.dtype)]),
        )
    q, next_q = q.float().split(batch.obs.shape[0], dim=1)
    next_q = next_q.detach()
    # y = r + gamma (1 - d) (min_i Q_i(s', a~') - alpha log pi(a~'|s')), one y for both critics.
    soft_value = next_q.min(dim=0).values - agent.alpha * next_action.log_prob
    y = batch.rew + agent.cfg.gamma * (1.0 - batch.terminated) * soft_value
    # The sum of the critics' MSEs (the authors halve it: Adam's step does not change with that).
    loss = ((q - y.unsqueeze(0)) ** 2).mean(dim=1).sum()
    return loss, q.detach().mean()


def critic_step(
    agent: Agent, batch: Batch, next_action: NextActions, critic_loss=critic_loss
) -> tuple[torch.Tensor, torch.Tensor]:
    """One gradient step on both critics (`critic_loss`: above, or --compile's); no polyak."""
    loss, mean_q = critic_loss(agent, batch, next_action)
    agent.critic_optimizer.zero_grad(set_to_none=True)
    loss.backward()
    agent.critic_optimizer.step()
    return loss.detach(), mean_q


def policy_loss(agent: Agent, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """-(min over the critics of Q_i(s, a~) - alpha log pi(a~|s)), critics in eval mode, a~ ~
    pi(.|s) reparameterised, policy in training mode; and log pi detached, for alpha's loss."""
    with agent.autocast():
        action, log_prob = agent.policy.sample(obs)
        # The critics' parameters are detached: the policy loss gives them no gradient.
        q = agent.critic_ensemble(obs, action, detach_params=True).float().min(dim=0).values
    log_prob = log_prob.float()
    return (agent.alpha * log_prob - q).mean(), log_prob.detach()


def policy_gradient(
    agent: Agent, obs: torch.Tensor, policy_loss=policy_loss
) -> tuple[torch.Tensor, torch.Tensor]:
    """The policy loss and log pi, with the loss's gradient in the policy's .grad."""
    loss, log_prob = policy_loss(agent, obs)
    loss.backward()
    return loss.detach(), log_prob


def policy_step(agent: Agent, obs: torch.Tensor, policy_gradient=policy_gradient) -> torch.Tensor:
    """One gradient step on the policy, then alpha's (if learned)."""
    agent.policy_optimizer.zero_grad(set_to_none=True)
    loss, log_prob = policy_gradient(agent, obs)
    agent.policy_optimizer.step()
    if agent.alpha_optimizer is not None:
        agent.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss(agent, log_prob).backward()
        agent.alpha_optimizer.step()
    return loss


def alpha_loss(agent: Agent, log_prob: torch.Tensor) -> torch.Tensor:
    """alpha (entropy - target entropy), entropy = -mean log pi: the authors' form (alpha, not
    log alpha)."""
    return agent.log_alpha.exp() * (-log_prob.mean() - agent.target_entropy)
