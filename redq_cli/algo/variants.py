"""What REDQ, SAC, DroQ and CrossQ change in the one update of algo/agent.py: data plus small functions.

REDQ, SAC and DroQ are Algorithm 1 itself and differ only in configuration
(presets.py: N, M, G, DroQ's dropout and LayerNorm). CrossQ (Bhatt et al.,
ICLR 2024) differs in the five fields of `Variant`, each one line in
`CROSSQ` below, as the authors' code runs it (N = 2, G = 1, policy delay 3;
critics 1024 wide by default here, 2048 in the paper: see
docs/performance.md):

    field                  Algorithm 1 (REDQ, SAC, DroQ)            CrossQ
    target_networks        polyak-averaged target critics           none: the online critics bootstrap
    critic_values          Q_targ_i(s', a~') for M random targets,  ONE pass over [s; s'], [a; a~'] in training
                           then Q_i(s, a) (two passes)              mode (batch statistics of the joint 2B batch),
                                                                    split into Q(s, a) and the detached Q(s', a~')
    actor_q                mean over the N critics                  min over the critics (in eval mode)
    alpha_loss             -log alpha (log pi + target entropy)     alpha (-mean log pi - target entropy)
    delayed_policy         one policy step after the G critic       a policy step after every policy_delay-th
                           steps, on the last minibatch             critic step counted over the whole run (a
                           (next actions for all G up front)        checkpointed counter), on that minibatch;
                                                                    next actions sampled per minibatch, since
                                                                    the policy may change between two of them
    eval_mode_at_rest      no: networks always in training mode     yes: eval mode (running statistics) between
                           (DroQ's dropout active in the targets)   steps and for acting; training mode only
                                                                    inside its own step (critics in the critic
                                                                    step, policy in the policy step)

The target y = r + gamma (1 - terminated) (min_i next_q_i - alpha log pi(a~'|s'))
and the critic loss sum_i MSE(Q_i(s, a), y) are written once (agent.py) for both.

CrossQ details taken from the authors' code rather than the paper's text: the
actor loss takes the min over the critics; the temperature loss is alpha (not
log alpha) times the entropy gap, stepped by an Adam with the default betas
(0.9, 0.999) at the shared learning rate 1e-3, while policy and critics use
betas (0.5, 0.999); the policy step uses the critic step's own minibatch.
Where this code differs: critic loss without the authors' factor 1/2 (Adam's
step does not depend on a constant factor of the loss, up to its epsilon),
and torch's default initialisation of the linear layers instead of Flax's
(LeCun normal weights, zero biases). Batch renormalization has no
hand-written backward, so CrossQ runs on the autograd implementation by
default (`--kernels auto` resolves to autograd and records why; `--kernels
fused` is refused) or, asked for by name, on `--kernels compiled`
(kernels/compiled_update.py: the same update as compiled programs).
"""

from __future__ import annotations

from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from typing import Callable, Optional

import torch
from torch import nn

from redq_cli.algo.buffer import Batch

# The functions below take the agent (algo/agent.py's Agent) and a minibatch's next actions (its NextActions:
# .action, .log_prob); agent.py imports this module, so they are not imported here for annotations.


@contextmanager
def training_mode(module: nn.Module):
    """Batch statistics (and running-statistics updates) inside; eval mode, the resting state, after."""
    module.train()
    try:
        yield
    finally:
        module.eval()


# ---------------------------------------------------------------------------- critic_values

def values_with_targets(agent, batch: Batch, members: Optional[torch.Tensor],
                        next_actions) -> tuple[torch.Tensor, torch.Tensor]:
    """Q_i(s, a) for the N online critics [N, B] and Q_targ_j(s', a~') for the target critics j in `members`
    [M, B] (all when None), in fp32; the targets first (DroQ's dropout draws in that order)."""
    with torch.no_grad(), agent.autocast():
        next_q = agent.target_ensemble(batch.next_obs, next_actions.action, members=members)
    with agent.autocast():
        q = agent.critic_ensemble(batch.obs, batch.act)
    return q.float(), next_q.float()


def values_from_joint_pass(agent, batch: Batch, members: Optional[torch.Tensor],
                           next_actions) -> tuple[torch.Tensor, torch.Tensor]:
    """CrossQ: one pass of the online critics over [s; s'], [a; a~'], split into Q(s, a) [N, B] and the
    detached Q(s', a~') [N, B] (no subset: batch-renormalized critics are evaluated together)."""
    with agent.autocast():
        q = agent.critic_ensemble(torch.cat([batch.obs, batch.next_obs]),
                                  torch.cat([batch.act, next_actions.action.to(batch.act.dtype)]))
    q_now, q_next = q.float().split(batch.obs.shape[0], dim=1)
    return q_now, q_next.detach()


# ---------------------------------------------------------------------------- actor_q and alpha_loss

def mean_over_critics(q: torch.Tensor) -> torch.Tensor:
    return q.mean(dim=0)


def min_over_critics(q: torch.Tensor) -> torch.Tensor:
    return q.min(dim=0).values


def log_alpha_times_entropy_gap(log_alpha: torch.Tensor, log_prob: torch.Tensor,
                                target_entropy: float) -> torch.Tensor:
    """-log alpha (log pi + target entropy): its gradient moves alpha towards the target entropy."""
    return -(log_alpha * (log_prob + target_entropy)).mean()


def alpha_times_entropy_gap(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """alpha (entropy - target entropy), entropy = -mean log pi: CrossQ's authors' form (alpha, not log alpha)."""
    return log_alpha.exp() * (-log_prob.mean() - target_entropy)


# ---------------------------------------------------------------------------- the variants

@dataclass(frozen=True)
class Variant:
    """The parts of the update an algorithm family sets (the table in this module's docstring)."""

    name: str
    target_networks: bool
    critic_values: Callable[..., tuple[torch.Tensor, torch.Tensor]]  # (agent, batch, members, next_actions)
    actor_q: Callable[[torch.Tensor], torch.Tensor]  # [N, B] -> [B]
    alpha_loss: Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor]  # (log_alpha, log_prob, target entropy)
    delayed_policy: bool
    eval_mode_at_rest: bool

    def critic_step_mode(self, agent):
        """The mode the critics run their critic step in."""
        return training_mode(agent.critic_ensemble) if self.eval_mode_at_rest else nullcontext()

    def policy_step_mode(self, agent):
        """The mode the policy runs its policy step in."""
        return training_mode(agent.policy) if self.eval_mode_at_rest else nullcontext()


ALGORITHM_1 = Variant("algorithm 1", target_networks=True, critic_values=values_with_targets,
                      actor_q=mean_over_critics, alpha_loss=log_alpha_times_entropy_gap,
                      delayed_policy=False, eval_mode_at_rest=False)
CROSSQ = Variant("crossq", target_networks=False, critic_values=values_from_joint_pass,
                 actor_q=min_over_critics, alpha_loss=alpha_times_entropy_gap,
                 delayed_policy=True, eval_mode_at_rest=True)


def variant_of(algo: str) -> Variant:
    """CrossQ's variant for `--algo crossq`; Algorithm 1 for REDQ, SAC and DroQ (and any N, M, G)."""
    return CROSSQ if algo == "crossq" else ALGORITHM_1
