"""A run's hyperparameters: `RunConfig`, a plain dataclass whose defaults are documented in one
block, and `resolve_config` (the preset of `algo`, then the user's settings, then the checks).

The command line's flags and help panels are made from these fields in cli/flags.py; config.json's
format, its migrations and version checks are runs/config_format.py's.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from redq_cli.algo.option_values import (
    HIDDEN_SETS,
    NONE_MEANS,
    format_alpha,
    parse_alpha,
    parse_env_kwargs,
    parse_widths,
)
from redq_cli.algo.presets import DEFAULT_RENORM_WARMUP, ID_LABELS, PRESETS, Preset, experiment_id
from redq_cli.algo.validation import validate
from redq_cli.checks import need_type
from redq_cli.errors import ConfigError

__all__ = [
    "ConfigError",
    "DEFAULT_RENORM_WARMUP",
    "ID_LABELS",
    "PRESETS",
    "Preset",
    "RunConfig",
    "experiment_id",
    "format_alpha",
    "parse_alpha",
    "parse_env_kwargs",
    "parse_widths",
    "resolve_config",
    "validate",
]


@dataclass
class RunConfig:
    """Every hyperparameter of a run, with its default; config.json records one.

    The REDQ defaults follow the official REDQ code (N=10, M=2, G=20, lr 3e-4, batch 256,
    gamma 0.99, tau 0.005, 5000 random start steps) with two differences: a learned temperature
    aims at the target entropy -|A| (the official code looks it up in a per-environment table),
    and the policy (and alpha) step comes after the G critic steps of an environment step, the
    paper's Algorithm 1 order. Each `:param:` text is also its flag's `--help` line (cli/flags.py).

    The environment:
    :param env: Env alias (lunar, bipedal, walker) or a Gymnasium id with Box actions.
    :param env_id: The Gymnasium id `env` resolves to.
    :param env_kwargs: Extra env constructor argument key=value (repeatable).

    The algorithm (the preset of `algo` sets N, M, G, the widths, lr and what has no flag):
    :param algo: Preset: sac (N=M=2,G=1), redq (N=10,M=2,G=20), droq (N=M=2,G=20,
        dropout+LayerNorm), crossq (N=M=2,G=1, batch renorm, no target networks, policy delay
        3).
    :param n_critics: Number of critics N.
    :param m_subset: Target-subset size M (M <= N).
    :param utd: Critic updates per env step G.
    :param alpha: Entropy temperature: a positive number (fixed, as in the report) or 'auto'
        (learned, target entropy -|A|).
    :param dropout: Dropout rate in each critic hidden layer (droq's, from the preset).
    :param layer_norm: LayerNorm after each critic hidden layer (droq's, from the preset).
    :param policy_hidden: Policy hidden widths (overrides --hidden for the policy).
    :param critic_hidden: Critic hidden widths (overrides --hidden for the critics).
    :param lr: Adam learning rate for policy, critics and alpha.
    :param adam_betas: Adam's betas of the policy and critic optimizers (from the preset).
    :param policy_delay: crossq: critic steps per policy and alpha step.
    :param batch_renorm: Batch renormalization in policy and critics, no target networks
        (crossq's, from the preset).
    :param renorm_warmup: crossq: training-mode calls of each batch-renorm layer with plain
        batch statistics before renormalizing.
    :param batch_size: Minibatch size.
    :param buffer_size: Replay buffer capacity (transitions).
    :param gamma: Discount factor.
    :param tau: Polyak rate: target <- (1-tau) target + tau online (rho = 1 - tau).
    :param start_steps: Uniform random actions before the first update.

    The schedule:
    :param steps: Total environment steps.
    :param seed: Seeds torch, numpy, env resets and random actions.
    :param eval_every: Deterministic evaluation every K steps (0: never).
    :param eval_episodes: Episodes per evaluation.
    :param save_every: Checkpoint every K steps (0: only at the end).
    :param keep: Checkpoints kept (latest and best are never removed).
    :param milestone_every: Also checkpoint at every multiple of K steps and keep those for
        good, beyond --keep (for `render --checkpoints`; 0: none).
    :param video_every: Record an evaluation episode mp4 every K steps (0: never).
    :param log_every: Environment steps between scalar read-outs (host syncs).

    How the same update is computed:
    :param device: auto (CUDA if present), cpu or cuda.
    :param threads: torch CPU threads (0: automatic: one thread or all cores, whichever trains
        faster on this machine now, measured as it trains).
    :param precision: fp32 or bf16 (hidden-layer matmuls in bf16; fp32 weights, output layers,
        targets and losses).
    :param compile: torch.compile the update.
    :param kernels: The update's implementation: fused (hand-written kernels, tested equal to
        autograd), autograd (plain autograd), compiled (the whole update torch.compile'd, crossq
        included; fp32), sparse-dropout (droq: dropout masks drawn as dropped positions),
        fastest-matmul (each product on oneDNN or MKL, as measured fastest on this CPU; fp32) or
        auto (fused where it supports the run: not droq, crossq or --compile).
    """

    env: str = "lunar"
    env_id: str = "LunarLander-v3"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo: str = "redq"
    n_critics: int = 10
    m_subset: int = 2
    utd: int = 20
    alpha: Optional[float] = None
    dropout: float = 0.0
    layer_norm: bool = False
    policy_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    adam_betas: tuple[float, float] = (0.9, 0.999)
    policy_delay: int = 1
    batch_renorm: bool = False
    renorm_warmup: int = DEFAULT_RENORM_WARMUP
    batch_size: int = 256
    buffer_size: int = 1_000_000
    gamma: float = 0.99
    tau: float = 0.005
    start_steps: int = 5000
    steps: int = 200_000
    seed: int = 0
    eval_every: int = 5000
    eval_episodes: int = 5
    save_every: int = 10_000
    keep: int = 3
    milestone_every: int = 0
    video_every: int = 0
    log_every: int = 1000
    device: str = "auto"
    threads: int = 0
    precision: str = "fp32"
    compile: bool = False
    kernels: str = "auto"

    @property
    def alpha_auto(self) -> bool:
        return self.alpha is None

    @property
    def experiment_id(self) -> str:
        return experiment_id(self)

    def to_json(self) -> dict[str, Any]:
        """The fields as JSON (tuples as lists) and the experiment id: config.json's settings."""
        data = {
            name: list(value) if isinstance(value, tuple) else value
            for name, value in dataclasses.asdict(self).items()
        }
        data["experiment_id"] = self.experiment_id
        return data

    @classmethod
    def from_json(cls, data: Any, source: str = "config.json") -> "RunConfig":
        """`to_json()`'s record back: known keys only, each of its field's type, then `validate`.

        A key missing (a field added since) takes today's default, which reproduces the old
        behaviour. Records of older versions are read by runs/config_format.py, which migrates
        them first. Any problem raises ConfigError naming `source` and the reason.
        """
        try:
            return cls._from_json(data)
        except ConfigError as exc:
            raise ConfigError(f"{source} is damaged: {exc}") from None

    @classmethod
    def _from_json(cls, data: Any) -> "RunConfig":
        if not isinstance(data, dict):
            raise ConfigError(f"expected a JSON object, got {type(data).__name__}")
        names = field_names()
        unknown = set(data) - set(names) - {"experiment_id"}
        if unknown:
            raise ConfigError(f"unknown key(s) {', '.join(sorted(unknown))}")
        hints = _field_hints()
        cfg = cls(**{n: need_type(data[n], hints[n], n, ConfigError) for n in names if n in data})
        if cfg.algo not in PRESETS:
            raise ConfigError(f"unknown algo {cfg.algo!r}")
        validate(cfg)
        return cfg


def field_names() -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(RunConfig))


def field_default(name: str) -> Any:
    f = next(f for f in dataclasses.fields(RunConfig) if f.name == name)
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def resolve_config(algo: str = "redq", **overrides: Any) -> RunConfig:
    """Apply the preset of `algo`, then the user's overrides, then validate.

    Overrides whose value is None are "not given", except where None is itself a value
    (option_values.NONE_MEANS: alpha=None is auto); values are passed already parsed. A list for a
    tuple field becomes the tuple (check_field_types).
    """
    algo = algo.lower()
    if algo not in PRESETS:
        raise ConfigError(f"unknown --algo {algo!r}; choose one of: {', '.join(PRESETS)}")
    base = {**PRESETS[algo].settings(), "algo": algo}
    given = {k: v for k, v in overrides.items() if v is not None or k in NONE_MEANS}
    hidden = given.pop("hidden", None)  # --hidden: the widths of policy and critics alike
    if hidden is not None:
        for name in HIDDEN_SETS:
            given.setdefault(name, hidden)
    unknown = set(given) - set(field_names())
    if unknown:
        raise ConfigError(f"unknown setting(s): {', '.join(sorted(unknown))}")
    cfg = RunConfig(**{**base, **given})
    check_field_types(cfg)
    validate(cfg)
    return cfg


@functools.lru_cache(maxsize=None)
def _field_hints() -> dict[str, Any]:
    """RunConfig's field types, resolved once: resolving them per config cost a 10,000-run sweep
    plan seconds."""
    return typing.get_type_hints(RunConfig)


def check_field_types(cfg: RunConfig) -> None:
    """Every field of the type it is declared with (the rule config.json is read by), so a value
    from the Python API (steps=300.5, seed='3', n_critics=True) is a ConfigError, never a config
    written and then called damaged by every later command."""
    hints = _field_hints()
    for f in dataclasses.fields(RunConfig):
        setattr(cfg, f.name, need_type(getattr(cfg, f.name), hints[f.name], f.name, ConfigError))
