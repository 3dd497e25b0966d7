"""One environment step's whole update (Algorithm 1, lines 6-12) as compiled programs, Adam and polyak inside.

`--kernels compiled`: an implementation of `Agent.update(batches)` for every agent (SAC, REDQ, DroQ and
CrossQ). It reads and writes only the agent's own state, so checkpoints, resume and `state_dict` are those
of the autograd implementation (a run may switch between the two at resume):

- the networks: `agent.policy`, `agent.critic_ensemble`, `agent.target_ensemble` (none for CrossQ),
  `agent.log_alpha`, and CrossQ's batch-renormalization buffers (running mean and variance, call counter),
  which the programs update in place as the reference's training-mode passes do;
- the optimizers' state: `agent.{critic,policy,alpha}_optimizer.state[p]` ("step", "exp_avg",
  "exp_avg_sq", the layout torch.optim.Adam keeps and saves) and their lr, betas and eps;
- the reference implementation's Algorithm-1 pieces, unchanged (it subclasses agent.py's AutogradUpdate):
  `sample_next_actions`, `target_members`, `critic_objective_eager`, `policy_loss_eager`, the variant's
  `alpha_loss`, `polyak_update`.

Per environment step it runs the same computation as the reference, in the same order, drawing the same
random numbers (subset draws, action noise, dropout, in the same order):

    next actions for all G minibatches           (eager: agent.sample_next_actions)
    G times: critic_step                         (one compiled program: target, loss, its gradient by
                                                  torch.autograd.grad, Adam on every critic, polyak)
    policy_and_alpha_step                        (one compiled program: policy loss and gradient, alpha
                                                  loss and gradient, both Adam steps)

CrossQ (variants.py) runs the same two programs in its own order: per minibatch its next actions (eager,
policy in eval mode), the critic step (critics in training mode: the joint pass over [s; s'] updates their
running statistics; no targets, so no polyak), and after every policy_delay-th critic step of the run the
policy step (policy in training mode, critics in eval mode). The modes are set eagerly around each
program, as the reference sets them around its step; each program always sees the same modes, so Dynamo
compiles each once.

What differs from the reference is how the numbers are computed: gradients come from
`torch.autograd.grad` traced into the program (not `.backward()`: Dynamo cannot trace it, and would
split the program there), Adam is `adam_step_` below, the formula of torch's Adam without weight decay
or amsgrad written as foreach operations (torch's fused CPU kernel cannot be traced), and inductor fuses
the elementwise work into loops of its own. `.grad` fields are left untouched.
`compile=False` runs the same two functions eagerly: the written-out Adam and autograd.grad on their own.

The programs go through kernels/speed.py's `compiled`, as `--compile` does: random numbers inside them
are drawn by eager torch (inductor's `fallback_random`), in program order, so a run consumes its random
stream as the reference does; tests/test_compiled_update.py checks losses, weights, optimizer state and
CrossQ's renorm buffers against the reference update by update. On CUDA with REDQ_CUDA_GRAPHS=1 `compiled`
replays each program as a CUDA graph (not yet run on a GPU by this project).
"""

from __future__ import annotations

from typing import Callable

import torch

from redq_cli.algo.agent import AutogradUpdate, untimed
from redq_cli.algo.kernels.speed import compiled

Tensors = list[torch.Tensor]


def adam_state(optimizer: torch.optim.Optimizer, params: Tensors) -> tuple[Tensors, Tensors, Tensors]:
    """(steps, exp_avgs, exp_avg_sqs) of `params` in `optimizer.state`, created as torch's Adam creates them.

    Read at every call, not once: `load_state_dict` (a resume) replaces these tensors.
    """
    steps, exp_avgs, exp_avg_sqs = [], [], []
    for p in params:
        state = optimizer.state[p]
        if not state:  # torch.optim.Adam's lazy initialisation (a float32 step tensor beside the parameter)
            state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
            state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        steps.append(state["step"])
        exp_avgs.append(state["exp_avg"])
        exp_avg_sqs.append(state["exp_avg_sq"])
    return steps, exp_avgs, exp_avg_sqs


def adam_hyperparameters(optimizer: torch.optim.Optimizer) -> tuple[float, float, float, float]:
    group = optimizer.param_groups[0]
    if group["weight_decay"] or group["amsgrad"] or group["maximize"] or len(optimizer.param_groups) != 1:
        raise ValueError("the written-out Adam covers one parameter group without weight decay, amsgrad or maximize")
    return group["lr"], group["betas"][0], group["betas"][1], group["eps"]


@torch.no_grad()
def adam_step_(params: Tensors, grads: Tensors, state: tuple[Tensors, Tensors, Tensors],
               lr: float, beta1: float, beta2: float, eps: float) -> None:
    """torch.optim.Adam's update (no weight decay, no amsgrad), in place on params and state:

        m <- beta1 m + (1 - beta1) g,   v <- beta2 v + (1 - beta2) g^2,   t <- t + 1
        p <- p - lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)
    """
    steps, exp_avgs, exp_avg_sqs = state
    torch._foreach_add_(steps, 1.0)
    torch._foreach_lerp_(exp_avgs, grads, 1.0 - beta1)
    torch._foreach_mul_(exp_avg_sqs, beta2)
    torch._foreach_addcmul_(exp_avg_sqs, grads, grads, value=1.0 - beta2)
    for p, t, m, v in zip(params, steps, exp_avgs, exp_avg_sqs):
        step_size = lr / (1.0 - beta1 ** t)
        denom = v.sqrt() / (1.0 - beta2 ** t).sqrt() + eps
        p.sub_(step_size * m / denom)


class WholeUpdate(AutogradUpdate):
    """`update(batches)` of any agent (SAC, REDQ, DroQ, CrossQ) as two compiled programs.

    `--kernels compiled`: make_agent builds it as the agent's implementation. Its parts come from agent.py's
    AutogradUpdate (the next actions, the target subset, the critic objective, the policy loss, polyak);
    `compile=False` (tests, bench/whole_update.py) runs the same two functions eagerly.
    """

    name = "compiled"

    def __init__(self, agent, compile: bool = True) -> None:
        super().__init__(agent)
        self.critic_params = list(agent.critic_ensemble.parameters())
        self.policy_params = list(agent.policy.parameters())
        self.compiled_critic_step = self._compiled(self.critic_step_eager) if compile else self.critic_step_eager
        self.compiled_policy_and_alpha_step = (self._compiled(self.policy_and_alpha_step_eager) if compile
                                               else self.policy_and_alpha_step_eager)

    def _compiled(self, fn: Callable) -> Callable:
        """fn through kernels/speed.py's `compiled` (torch.compile; CUDA graphs on CUDA with REDQ_CUDA_GRAPHS=1)."""
        import torch._dynamo.config as dynamo_config

        dynamo_config.trace_autograd_ops = True  # torch.autograd.grad inside the program, not a split there
        return compiled(fn, self.agent.device)

    def critic_step_eager(self, batch, next_actions, critic_state: tuple) -> tuple[torch.Tensor, torch.Tensor]:
        """Lines 7-11 for one minibatch: subset, target, loss, gradient, Adam on all critics, polyak (CrossQ:
        the joint pass, whose training-mode renorm layers update their buffers, and no polyak)."""
        loss, mean_q = self.critic_objective_eager(batch, self.target_members(), next_actions)
        grads = torch.autograd.grad(loss, self.critic_params)
        adam_step_(self.critic_params, list(grads), critic_state, *adam_hyperparameters(self.agent.critic_optimizer))
        if self._target_params:
            self.polyak_update()
        return loss.detach(), mean_q

    def policy_and_alpha_step_eager(self, obs: torch.Tensor, policy_state: tuple,
                                    alpha_state: tuple | None) -> tuple[torch.Tensor]:
        """Line 12 and the alpha step: both losses and gradients first, then both Adam steps (as the reference)."""
        agent = self.agent
        loss, log_prob = self.policy_loss_eager(obs)
        grads = torch.autograd.grad(loss, self.policy_params)
        if alpha_state is not None:
            alpha_loss = self.variant.alpha_loss(agent.log_alpha, log_prob, agent.target_entropy)
            (alpha_grad,) = torch.autograd.grad(alpha_loss, [agent.log_alpha])
        adam_step_(self.policy_params, list(grads), policy_state, *adam_hyperparameters(agent.policy_optimizer))
        if alpha_state is not None:
            adam_step_([agent.log_alpha], [alpha_grad], alpha_state, *adam_hyperparameters(agent.alpha_optimizer))
        return (loss.detach(),)  # a tuple, as `compiled` expects of a program's outputs

    # AutogradUpdate.update runs the loop (next actions, the G critic steps, the policy step where due, for
    # Algorithm 1 and CrossQ alike); these two steps are the compiled programs it calls.

    def critic_step(self, batch, next_actions,
                    lap: Callable[[str], None] = untimed) -> tuple[torch.Tensor, torch.Tensor]:
        """Lines 7-11 as one program on the critic optimizer's current state, in the variant's critic-step mode."""
        agent = self.agent
        critic_state = adam_state(agent.critic_optimizer, self.critic_params)
        with self.variant.critic_step_mode(agent):
            critic_loss, mean_q = self.compiled_critic_step(batch, next_actions, critic_state)
        agent.critic_steps += 1
        return critic_loss, mean_q

    def policy_and_alpha_step(self, obs: torch.Tensor) -> torch.Tensor:
        """The policy and alpha program on the optimizers' current state, in the variant's policy-step mode."""
        agent = self.agent
        policy_state = adam_state(agent.policy_optimizer, self.policy_params)
        alpha_state = (adam_state(agent.alpha_optimizer, [agent.log_alpha])
                       if agent.alpha_optimizer is not None else None)
        with self.variant.policy_step_mode(agent):
            (policy_loss,) = self.compiled_policy_and_alpha_step(obs, policy_state, alpha_state)
        return policy_loss

    def describe(self, choice) -> str:
        return ("compiled: one env step's update as two torch.compile'd programs, written-out Adam and polyak "
                f"inside (kernels/compiled_update.py); {choice.why}")
