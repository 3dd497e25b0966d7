"""The floating-point work of one environment step, counted from the layer shapes (torch-free):
the matrix products, their bias terms, Adam and polyak, by part and phase, for `redq bench`'s floor
(what is counted and what is left out: docs/performance.md, "The floor").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

ADAM_FLOPS = (
    13  # lerp of m (3), v = b2 v + (1 - b2) g^2 (4), sqrt(v) / c + eps (3), p -= s m / d (3)
)
POLYAK_FLOPS = 3  # one lerp
PARTS = ("critic steps", "policy step", "acting")
PHASES = ("forward", "backward", "optimizer")


@dataclass(frozen=True)
class LayerShape:
    """One layer's matrix product on `rows` rows for each of `members` networks, and which gradients
    its backward computes (kernels/matmul_path.py chooses a path per shape)."""

    kind: str  # "linear" (a policy layer, nn.Linear) or "batched" (the critics' stacked layer)
    members: int
    rows: int
    fan_in: int
    fan_out: int
    weight_grad: bool
    input_grad: bool


@dataclass(frozen=True)
class LayerUse(LayerShape):
    """A layer shape run in one part of the env step, `per_env_step` times."""

    part: str  # one of PARTS
    per_env_step: float


@dataclass(frozen=True)
class Product:
    """`members` matrix products [m, k] @ [k, n], `per_env_step` times."""

    part: str
    phase: str  # "forward" or "backward"
    members: int
    m: int
    k: int
    n: int
    per_env_step: float

    @property
    def flops(self) -> float:
        return 2.0 * self.members * self.m * self.k * self.n * self.per_env_step


Layers = list[tuple[int, int]]  # (fan_in, fan_out) of each layer, first to last


def layer_sizes(cfg: Any, obs_dim: int, act_dim: int) -> tuple[Layers, Layers]:
    """(fan_in, fan_out) of the policy's layers (its trunk, then both heads as one layer, as they
    run) and of one critic's layers."""
    policy = [obs_dim, *cfg.policy_hidden]
    critic = [obs_dim + act_dim, *cfg.critic_hidden, 1]
    policy_layers = list(zip(policy[:-1], policy[1:])) + [(policy[-1], 2 * act_dim)]
    return policy_layers, list(zip(critic[:-1], critic[1:]))


def layer_uses(cfg: Any, obs_dim: int, act_dim: int) -> list[LayerUse]:
    """Every layer use of one env step, in the order the step runs them.

    Algorithm 1 (SAC, REDQ, DroQ): the next actions of all G minibatches in one policy pass of G x B
    rows; G times M target critics forward and N online critics forward and backward on B rows; one
    policy step (the policy forward and backward, the N critics to their input only). CrossQ: G
    critic steps, each a policy pass for its next actions (B rows) and one joint pass of the N
    critics over 2B rows; a policy step every policy_delay-th critic step."""
    policy_layers, critic_layers = layer_sizes(cfg, obs_dim, act_dim)
    b, g, n = cfg.batch_size, cfg.utd, cfg.n_critics
    uses: list[LayerUse] = []

    def run(part, kind, layers, members, rows, weight_grad, first_input_grad, times):
        for i, (fan_in, fan_out) in enumerate(layers):
            uses.append(
                LayerUse(
                    kind,
                    members,
                    rows,
                    fan_in,
                    fan_out,
                    weight_grad,
                    first_input_grad or i > 0 and weight_grad,
                    part=part,
                    per_env_step=times,
                )
            )

    # A batch renorm (CrossQ) before the first layer has parameters: its output, the first layer's
    # input, needs a gradient too.
    renormed = bool(cfg.batch_renorm)
    run("acting", "linear", policy_layers, 1, 1, False, False, 1)
    if cfg.algo == "crossq":
        run("critic steps", "linear", policy_layers, 1, b, False, False, g)
        run("critic steps", "batched", critic_layers, n, 2 * b, True, renormed, g)
        policy_steps = g / cfg.policy_delay
    else:
        run("critic steps", "linear", policy_layers, 1, g * b, False, False, 1)
        run("critic steps", "batched", critic_layers, cfg.m_subset, b, False, False, g)
        run("critic steps", "batched", critic_layers, n, b, True, renormed, g)
        policy_steps = 1
    run("policy step", "linear", policy_layers, 1, b, True, renormed, policy_steps)
    # The critics' weights are detached in the policy objective: only their input (the action) is
    # differentiated, through every layer.
    for fan_in, fan_out in critic_layers:
        uses.append(
            LayerUse(
                "batched",
                n,
                b,
                fan_in,
                fan_out,
                False,
                True,
                part="policy step",
                per_env_step=policy_steps,
            )
        )
    return uses


def products_of(uses: list[LayerUse]) -> list[Product]:
    """The matrix products the uses run: each forward, and dW and dx where they are needed."""
    products = []
    for u in uses:
        products.append(
            Product(u.part, "forward", u.members, u.rows, u.fan_in, u.fan_out, u.per_env_step)
        )
        if u.weight_grad:
            products.append(
                Product(u.part, "backward", u.members, u.fan_in, u.rows, u.fan_out, u.per_env_step)
            )
        if u.input_grad:
            products.append(
                Product(u.part, "backward", u.members, u.rows, u.fan_out, u.fan_in, u.per_env_step)
            )
    return products


def parameter_counts(cfg: Any, obs_dim: int, act_dim: int) -> tuple[int, int]:
    """(policy parameters, critic-ensemble parameters) from the layer shapes."""
    policy_layers, critic_layers = layer_sizes(cfg, obs_dim, act_dim)
    policy = sum(i * o + o for i, o in policy_layers)
    critic = sum(i * o + o for i, o in critic_layers)
    if cfg.layer_norm:  # DroQ: a LayerNorm's weight and bias after each hidden layer
        critic += sum(2 * width for width in cfg.critic_hidden)
    # CrossQ: a renorm's weight and bias on the input and after each hidden layer
    if cfg.batch_renorm:
        policy += sum(2 * width for width in (obs_dim, *cfg.policy_hidden))
        critic += sum(2 * width for width in (obs_dim + act_dim, *cfg.critic_hidden))
    return policy, cfg.n_critics * critic


def step_work(cfg: Any, obs_dim: int, act_dim: int) -> dict[str, dict[str, float]]:
    """FLOPs of one env step by part (PARTS) and phase (PHASES)."""
    work = {part: dict.fromkeys(PHASES, 0.0) for part in PARTS}
    uses = layer_uses(cfg, obs_dim, act_dim)
    for p in products_of(uses):
        work[p.part][p.phase] += p.flops
    for u in uses:  # the bias: added in the forward, summed over the rows for db
        bias = u.members * u.rows * u.fan_out * u.per_env_step
        work[u.part]["forward"] += bias
        work[u.part]["backward"] += bias if u.weight_grad else 0.0
    policy_params, critic_params = parameter_counts(cfg, obs_dim, act_dim)
    polyak = 0 if cfg.algo == "crossq" else POLYAK_FLOPS * critic_params
    work["critic steps"]["optimizer"] = cfg.utd * (ADAM_FLOPS * critic_params + polyak)
    policy_steps = cfg.utd / cfg.policy_delay if cfg.algo == "crossq" else 1
    work["policy step"]["optimizer"] = policy_steps * ADAM_FLOPS * policy_params
    return work


def total_flops(work: dict[str, dict[str, float]]) -> float:
    return sum(sum(phases.values()) for phases in work.values())
