"""`--kernels compiled`: an algorithm's critic step and policy step as one compiled program each,
around the algorithm's own update loop and on the agent's own state (so checkpoints are the
autograd ones), with Adam written out because torch's fused CPU kernel cannot be traced. How and
why: docs/performance.md, "How each implementation computes".
"""

from __future__ import annotations

from types import ModuleType
from typing import Optional

import torch

from redq_cli.algo.kernels.speed import compiled
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy
from redq_cli.algo.updates import redq
from redq_cli.algo.updates.parts import Implementation, Parts

Tensors = list[torch.Tensor]


def adam_state(
    optimizer: torch.optim.Optimizer, params: Tensors
) -> tuple[Tensors, Tensors, Tensors]:
    """(steps, exp_avgs, exp_avg_sqs) of `params` in `optimizer.state`, created as torch's Adam
    creates them.

    Read at every call, not once: `load_state_dict` (a resume) replaces these tensors.
    """
    steps, exp_avgs, exp_avg_sqs = [], [], []
    for p in params:
        state = optimizer.state[p]
        if (
            not state
        ):  # torch.optim.Adam's lazy initialisation (a float32 step tensor beside the parameter)
            state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
            state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        steps.append(state["step"])
        exp_avgs.append(state["exp_avg"])
        exp_avg_sqs.append(state["exp_avg_sq"])
    return steps, exp_avgs, exp_avg_sqs


def adam_hyperparameters(optimizer: torch.optim.Optimizer) -> tuple[float, float, float, float]:
    group = optimizer.param_groups[0]
    if (
        group["weight_decay"]
        or group["amsgrad"]
        or group["maximize"]
        or len(optimizer.param_groups) != 1
    ):
        raise ValueError(
            "the written-out Adam covers one parameter group without weight decay, amsgrad or "
            "maximize"
        )
    return group["lr"], group["betas"][0], group["betas"][1], group["eps"]


@torch.no_grad()
def adam_step_(
    params: Tensors,
    grads: Tensors,
    state: tuple[Tensors, Tensors, Tensors],
    lr: float,
    beta1: float,
    beta2: float,
    eps: float,
) -> None:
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
        step_size = lr / (1.0 - beta1**t)
        denom = v.sqrt() / (1.0 - beta2**t).sqrt() + eps
        p.sub_(step_size * m / denom)


def critic_program(algorithm: ModuleType, agent, critic_state: tuple, *step_args):
    """The algorithm's critic step with the gradient by autograd.grad and the written-out Adam."""
    loss, mean_q = algorithm.critic_loss(agent, *step_args)
    grads = torch.autograd.grad(loss, agent.critic_params)
    adam_step_(
        agent.critic_params,
        list(grads),
        critic_state,
        *adam_hyperparameters(agent.critic_optimizer),
    )
    if agent.target_ensemble is not None:  # CrossQ has none
        redq.polyak(agent)
    return loss.detach(), mean_q


def policy_program(
    algorithm: ModuleType,
    agent,
    policy_state: tuple,
    alpha_state: Optional[tuple],
    obs: torch.Tensor,
) -> tuple[torch.Tensor]:
    """The algorithm's policy step: both losses and gradients first, then both Adam steps."""
    policy_params = list(agent.policy.parameters())
    loss, log_prob = algorithm.policy_loss(agent, obs)
    grads = torch.autograd.grad(loss, policy_params)
    if alpha_state is not None:
        alpha_loss = algorithm.alpha_loss(agent, log_prob)
        (alpha_grad,) = torch.autograd.grad(alpha_loss, [agent.log_alpha])
    adam_step_(
        policy_params, list(grads), policy_state, *adam_hyperparameters(agent.policy_optimizer)
    )
    if alpha_state is not None:
        adam_step_(
            [agent.log_alpha],
            [alpha_grad],
            alpha_state,
            *adam_hyperparameters(agent.alpha_optimizer),
        )
    return (loss.detach(),)  # a tuple, as `compiled` expects of a program's outputs


def whole_step_parts(agent, algorithm: ModuleType, compile: bool = True) -> Parts:
    """The parts of `--kernels compiled`: the two programs (run eagerly with compile=False), each on
    its optimizers' current state (read at every call: a resume's load_state_dict replaces it)."""

    def critic(agent, critic_state, *step_args):
        return critic_program(algorithm, agent, critic_state, *step_args)

    def policy(agent, policy_state, alpha_state, obs):
        return policy_program(algorithm, agent, policy_state, alpha_state, obs)

    if compile:
        import torch._dynamo.config as dynamo_config

        dynamo_config.trace_autograd_ops = True  # autograd.grad inside the program, not a split
        critic, policy = compiled(critic, agent.device), compiled(policy, agent.device)

    def critic_step(agent, *step_args) -> tuple[torch.Tensor, torch.Tensor]:
        return critic(agent, adam_state(agent.critic_optimizer, agent.critic_params), *step_args)

    def policy_step(agent, obs: torch.Tensor) -> torch.Tensor:
        alpha_state = (
            adam_state(agent.alpha_optimizer, [agent.log_alpha])
            if agent.alpha_optimizer is not None
            else None
        )
        policy_state = adam_state(agent.policy_optimizer, list(agent.policy.parameters()))
        return policy(agent, policy_state, alpha_state, obs)[0]

    return Parts(TanhGaussianPolicy.distribution, critic_step, policy_step)


def describe(cfg, choice) -> str:
    return (
        "compiled: one env step's update as two torch.compile'd programs, written-out Adam and "
        f"polyak inside (kernels/compiled_update.py); {choice.why}"
    )


COMPILED = Implementation("compiled", CriticEnsemble, whole_step_parts, describe)
