"""SAC, REDQ and DroQ: one environment step's update, lines 5-12 of the REDQ paper's Algorithm 1.

REDQ (Chen et al. 2021) with N = M = 2 and G = 1 is SAC with clipped double Q. DroQ (Hiraoka et
al. 2022) is this same update on critics with dropout and LayerNorm (nets.py's CriticEnsemble),
which stay in training mode, so dropout is on in the target too. The loop around it (lines 1-4,
13) is train/trainer.py. All randomness (subsets, action noise, dropout) comes from torch's global
generator, drawn in the order this file reads.
"""

from __future__ import annotations

from typing import Optional

import torch

from redq_cli.algo.agent import Agent
from redq_cli.algo.buffer import Batch
from redq_cli.algo.updates.parts import NextActions, Parts, sample_next_actions


def update(agent: Agent, batches: list[Batch], parts: Parts) -> dict[str, torch.Tensor]:
    """Lines 5-12 on the G minibatches of one environment step. `parts`: this file's critic_step
    and policy_step, or what the run's implementation made of them (make_agent.py)."""
    n, m = agent.cfg.n_critics, agent.cfg.m_subset
    # Line 8 samples a~' ~ pi(.|s'). pi is fixed until line 12: one pass draws all G minibatches'.
    next_actions = sample_next_actions(agent, batches, parts.distribution)
    for batch, next_action in zip(batches, next_actions):  # lines 5-6: G minibatches (s,a,r,s',d)
        # Line 7: a set M of m distinct indices out of the N critics. With M = N (SAC) the min
        # ignores their order, so all critics are used as they are (the indices are still drawn).
        subset = torch.randperm(n, device=agent.device)[:m]
        every_critic = subset.shape[0] == n
        critic_loss, mean_q = parts.critic_step(
            agent, batch, next_action, None if every_critic else subset
        )  # lines 8-11
        agent.critic_steps += 1
    # Line 12, once, after the G critic steps (the paper's order), on the last minibatch; alpha.
    policy_loss = parts.policy_step(agent, batches[-1].obs)
    return {"critic_loss": critic_loss, "mean_q": mean_q, "policy_loss": policy_loss}


def critic_loss(
    agent: Agent, batch: Batch, next_action: NextActions, subset: Optional[torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lines 8-10 as one differentiable function (what --compile compiles): the loss and mean Q."""
    with torch.no_grad(), agent.autocast():
        # Q_targ,i(s', a~') for i in M only (all N when subset is None). First: DroQ draws its
        # dropout masks here, then in the online pass.
        next_q = agent.target_ensemble(batch.next_obs, next_action.action, members=subset).float()
    with agent.autocast():
        q = agent.critic_ensemble(batch.obs, batch.act).float()  # Q_i(s, a) of the N critics
    # Line 8: y = r + gamma (1 - d) (min_{i in M} Q_targ,i(s', a~') - alpha log pi(a~'|s')), one y
    # for all N critics; bootstrapping is masked by `terminated` only, never by a time limit.
    soft_value = next_q.min(dim=0).values - agent.alpha * next_action.log_prob
    y = batch.rew + agent.cfg.gamma * (1.0 - batch.terminated) * soft_value
    # Line 10's loss: the sum over the N critics of each one's mean squared error to y.
    loss = ((q - y.unsqueeze(0)) ** 2).mean(dim=1).sum()
    return loss, q.detach().mean()


def critic_step(
    agent: Agent,
    batch: Batch,
    next_action: NextActions,
    subset: Optional[torch.Tensor],
    critic_loss=critic_loss,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lines 8-11 for one minibatch (`critic_loss`: the one above, or --compile's compiled one)."""
    loss, mean_q = critic_loss(agent, batch, next_action, subset)
    agent.critic_optimizer.zero_grad(set_to_none=True)
    loss.backward()
    agent.critic_optimizer.step()  # line 10: one gradient step on every phi_i (one Adam, stacked)
    polyak(agent)  # line 11
    return loss.detach(), mean_q


@torch.no_grad()
def polyak(agent: Agent) -> None:
    """Line 11: phi_targ,i <- rho phi_targ,i + (1 - rho) phi_i (rho = 1 - tau), in one op."""
    torch._foreach_lerp_(agent.target_params, agent.critic_params, agent.cfg.tau)


def policy_loss(agent: Agent, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Line 12's loss: -(mean over the N critics of Q_i(s, a~) - alpha log pi(a~|s)), a~ ~ pi(.|s)
    reparameterised (what --compile compiles); and log pi detached, for alpha's loss."""
    with agent.autocast():
        action, log_prob = agent.policy.sample(obs)
        # The critics' parameters are detached: the policy loss gives them no gradient.
        q = agent.critic_ensemble(obs, action, detach_params=True).float().mean(dim=0)
    log_prob = log_prob.float()
    return (agent.alpha * log_prob - q).mean(), log_prob.detach()


def policy_gradient(
    agent: Agent, obs: torch.Tensor, policy_loss=policy_loss
) -> tuple[torch.Tensor, torch.Tensor]:
    """The policy loss and log pi, the loss's gradient in the policy's .grad (autograd here;
    `--kernels fused` writes it out)."""
    loss, log_prob = policy_loss(agent, obs)
    loss.backward()
    return loss.detach(), log_prob


def policy_step(agent: Agent, obs: torch.Tensor, policy_gradient=policy_gradient) -> torch.Tensor:
    """Line 12's gradient step on theta, then alpha's towards the target entropy -|A| (if
    learned)."""
    agent.policy_optimizer.zero_grad(set_to_none=True)
    loss, log_prob = policy_gradient(agent, obs)
    agent.policy_optimizer.step()
    if agent.alpha_optimizer is not None:
        agent.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss(agent, log_prob).backward()
        agent.alpha_optimizer.step()
    return loss


def alpha_loss(agent: Agent, log_prob: torch.Tensor) -> torch.Tensor:
    """-log alpha (log pi + target entropy): its gradient moves alpha towards the target entropy."""
    return -(agent.log_alpha * (log_prob + agent.target_entropy)).mean()
