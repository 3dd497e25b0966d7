"""The floating-point work of one environment step, counted from the layer shapes (torch-free maths).

One env step of training, as `redq bench` times it, is the action, G critic steps and the policy
step(s). Each is a list of layer uses: a policy layer (one `nn.Linear` on `rows` rows) or a critic
layer (the ensemble's `members` critics at once), and which gradients its backward computes:

    forward    2 rows in out per member, and rows out for the bias
    backward   dW = x^T dy: 2 in rows out, and db: rows out      (when the weights need a gradient)
               dx = dy W^T: 2 rows out in       (when the input needs one: not a first layer's
                                                 input of data, unless a batch renorm precedes it)
    optimizer  Adam: ADAM_FLOPS per parameter stepped; polyak: POLYAK_FLOPS per target parameter

Counted: the matrix products, their bias terms, Adam and polyak. Not counted: activations, dropout,
LayerNorm, batch renormalization, the squashed Gaussian, the losses and alpha's one-parameter step
(elementwise work on [rows, width] tensors, a few per cent of the products at width 256).

Algorithm 1 (SAC, REDQ, DroQ) per env step: the next actions of all G minibatches in one policy
pass of G x B rows; G times M target critics forward and N online critics forward and backward on
B rows, Adam and polyak; one policy step (policy forward and backward, the N critics forward and
backward to their input only, Adam). CrossQ per env step: G critic steps, each a policy pass for
its next actions (B rows) and one joint pass of the N critics over 2B rows, forward and backward,
and Adam (no targets, no polyak); a policy step every policy_delay-th critic step.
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
class LayerUse:
    """One layer run on `rows` rows for each of `members` networks, `per_env_step` times."""

    part: str  # one of PARTS
    network: str  # "policy" (nn.Linear) or "critics" (the ensemble's batched layer)
    members: int
    rows: int
    fan_in: int
    fan_out: int
    weight_grad: bool
    input_grad: bool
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
    """(fan_in, fan_out) of the policy's layers (its trunk, then both heads as one layer, as they run)
    and of one critic's layers."""
    policy = [obs_dim, *cfg.policy_hidden]
    critic = [obs_dim + act_dim, *cfg.critic_hidden, 1]
    policy_layers = list(zip(policy[:-1], policy[1:])) + [(policy[-1], 2 * act_dim)]
    return policy_layers, list(zip(critic[:-1], critic[1:]))


def layer_uses(cfg: Any, obs_dim: int, act_dim: int) -> list[LayerUse]:
    """Every layer use of one env step (the module docstring), in the order the step runs them."""
    policy_layers, critic_layers = layer_sizes(cfg, obs_dim, act_dim)
    b, g, n = cfg.batch_size, cfg.utd, cfg.n_critics
    uses: list[LayerUse] = []

    def run(part, network, layers, members, rows, weight_grad, first_input_grad, times):
        for i, (fan_in, fan_out) in enumerate(layers):
            uses.append(
                LayerUse(
                    part,
                    network,
                    members,
                    rows,
                    fan_in,
                    fan_out,
                    weight_grad,
                    first_input_grad or i > 0 and weight_grad,
                    times,
                )
            )

    # A batch renorm (CrossQ) before the first layer has parameters: its output, the first layer's
    # input, needs a gradient too.
    renormed = bool(cfg.batch_renorm)
    run("acting", "policy", policy_layers, 1, 1, False, False, 1)
    if cfg.algo == "crossq":
        run("critic steps", "policy", policy_layers, 1, b, False, False, g)
        run("critic steps", "critics", critic_layers, n, 2 * b, True, renormed, g)
        policy_steps = g / cfg.policy_delay
    else:
        run("critic steps", "policy", policy_layers, 1, g * b, False, False, 1)
        run("critic steps", "critics", critic_layers, cfg.m_subset, b, False, False, g)
        run("critic steps", "critics", critic_layers, n, b, True, renormed, g)
        policy_steps = 1
    run("policy step", "policy", policy_layers, 1, b, True, renormed, policy_steps)
    # The critics' weights are detached in the policy objective: only their input (the action) is
    # differentiated, through every layer.
    for fan_in, fan_out in critic_layers:
        uses.append(
            LayerUse("policy step", "critics", n, b, fan_in, fan_out, False, True, policy_steps)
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
    if (
        cfg.batch_renorm
    ):  # CrossQ: a renorm's weight and bias on the input and after each hidden layer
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
