"""The resolved run configuration, algorithm presets and experiment ids.

Everything a run needs to be reproduced lives in one `RunConfig`, written to
`config.json`. `resolve_config` turns user flags (possibly partial) into a
validated config; every rule it enforces raises `ConfigError` with one line a
user can act on.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from redq_cli.algo.kernels import KERNELS, fused_unsupported_reason


class ConfigError(ValueError):
    """Bad user input: the CLI prints the message on one line and exits with 2."""


@dataclass(frozen=True)
class Preset:
    """Ensemble shape, architecture and optimizer settings of a named algorithm."""

    n_critics: int  # N: size of the critic ensemble
    m_subset: int  # M: critics minimised over in the target
    utd: int  # G: critic updates per environment step (update-to-data ratio)
    dropout: float = 0.0  # DroQ: dropout rate in each critic hidden layer
    layer_norm: bool = False  # DroQ: LayerNorm after each critic hidden layer
    policy_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    adam_betas: tuple[float, float] = (0.9, 0.999)  # policy and critic optimizers (alpha's keeps torch's default)
    policy_delay: int = 1  # CrossQ: critic steps per policy (and alpha) step
    batch_renorm: bool = False  # CrossQ: Batch Renormalization in policy and critics, no target networks
    # RunConfig fields whose value, where it differs from this preset's, the experiment id names.
    # Empty for sac/redq/droq: their ids are the report's Table 1 names and never named widths or rates.
    id_fields: tuple[str, ...] = ()


PRESETS: dict[str, Preset] = {
    # Soft Actor-Critic with clipped double Q (Haarnoja et al. 2018).
    "sac": Preset(n_critics=2, m_subset=2, utd=1),
    # REDQ paper defaults (Chen et al. 2021).
    "redq": Preset(n_critics=10, m_subset=2, utd=20),
    # Dropout Q-functions (Hiraoka et al. 2022).
    "droq": Preset(n_critics=2, m_subset=2, utd=20, dropout=0.01, layer_norm=True),
    # CrossQ (Bhatt et al. 2024), as the authors' code sets it up (crossq.py), except the critic width:
    # 1024 (as the SBX port), not the paper's 2048, which costs as much as REDQ N10 G20 here (docs/performance.md).
    "crossq": Preset(n_critics=2, m_subset=2, utd=1, critic_hidden=(1024, 1024), lr=1e-3, adam_betas=(0.5, 0.999),
                     policy_delay=3, batch_renorm=True,
                     id_fields=("critic_hidden", "policy_hidden", "lr", "policy_delay", "renorm_warmup")),
}
# How the experiment id names a field that differs from the preset, e.g. CROSSQ_alphaauto_critic2048x2048.
ID_LABELS = {"critic_hidden": "critic", "policy_hidden": "policy", "lr": "lr", "policy_delay": "delay",
             "renorm_warmup": "warmup"}
DEFAULT_RENORM_WARMUP = 100_000  # CrossQ: training-mode calls of a layer with plain batch statistics


@dataclass
class RunConfig:
    """Every hyperparameter of a run. Defaults follow the official REDQ code."""

    # --- environment ---
    env: str = "lunar"  # what the user typed (alias or Gymnasium id)
    env_id: str = "LunarLander-v3"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    # --- algorithm ---
    algo: str = "redq"
    n_critics: int = 10
    m_subset: int = 2
    utd: int = 20
    alpha: Optional[float] = None  # None: learned (auto) towards target entropy -|A|
    dropout: float = 0.0
    layer_norm: bool = False
    policy_hidden: tuple[int, ...] = (256, 256)  # config.json before CrossQ had one `hidden` for both
    critic_hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    adam_betas: tuple[float, float] = (0.9, 0.999)
    policy_delay: int = 1  # crossq only: critic steps per policy step (the others: one per env step)
    batch_renorm: bool = False  # crossq only
    renorm_warmup: int = DEFAULT_RENORM_WARMUP  # crossq only
    batch_size: int = 256
    buffer_size: int = 1_000_000
    gamma: float = 0.99
    tau: float = 0.005  # polyak: target <- (1 - tau) * target + tau * online (rho = 0.995)
    start_steps: int = 5000  # uniform random actions before the first update
    # --- schedule ---
    steps: int = 200_000
    seed: int = 0
    eval_every: int = 5000
    eval_episodes: int = 5
    save_every: int = 10_000
    keep: int = 3
    milestone_every: int = 0  # checkpoints at multiples of this are never rotated away (0: none)
    video_every: int = 0
    log_every: int = 1000  # env steps between scalar read-outs (host syncs)
    # --- execution ---
    device: str = "auto"
    threads: int = 0  # 0: leave torch's default
    precision: str = "fp32"
    compile: bool = False
    kernels: str = "auto"  # the update's implementation (algo/kernels/): auto, fused or autograd

    @property
    def alpha_auto(self) -> bool:
        return self.alpha is None

    @property
    def experiment_id(self) -> str:
        return experiment_id(self)

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        for name in TUPLE_FIELDS:
            data[name] = list(data[name])
        data["experiment_id"] = self.experiment_id
        return data

    @classmethod
    def from_json(cls, data: Any, source: str = "config.json") -> "RunConfig":
        """Parse a config record: known keys only, each of its field's type, then `validate`.

        Keys missing from an older config.json take today's defaults (every
        field added since has a default that reproduces the old behaviour).
        Any problem raises ConfigError naming `source` and the reason.
        """
        try:
            return cls._from_json(data)
        except ConfigError as exc:
            raise ConfigError(f"{source} is damaged: {exc}") from None

    @classmethod
    def _from_json(cls, data: Any) -> "RunConfig":
        if not isinstance(data, dict):
            raise ConfigError(f"expected a JSON object, got {type(data).__name__}")
        if "hidden" in data and {"policy_hidden", "critic_hidden"} & set(data):
            raise ConfigError("both the old key hidden and its successors policy_hidden/critic_hidden")
        data = migrate_config_json(data)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(fields) - RECORD_KEYS
        if unknown:
            raise ConfigError(f"unknown key(s) {', '.join(sorted(unknown))}")
        hints = typing.get_type_hints(cls)
        kwargs = {name: _typed(name, data[name], hints[name]) for name in fields if name in data}
        cfg = cls(**kwargs)
        if cfg.algo not in PRESETS:
            raise ConfigError(f"unknown algo {cfg.algo!r}")
        validate(cfg)
        return cfg


# Keys config.json holds beside the fields: derived or provenance, never read back into a RunConfig.
RECORD_KEYS = {"experiment_id", "command", "versions", "created_at", "resume_overrides"}


def _typed(name: str, value: Any, hint: Any) -> Any:
    """`value` as field `name` of type `hint` holds it, or ConfigError (bool is not an int here)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union and type(None) in args:  # Optional[X]
        return None if value is None else _typed(name, value, next(a for a in args if a is not type(None)))
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif hint is str:
        ok = isinstance(value, str)
    elif origin is tuple:  # tuple[int, ...] or tuple[float, float], stored as a JSON list
        kinds = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        ok = isinstance(value, (list, tuple)) and len(kinds) == len(value) and all(
            isinstance(v, (int, float) if kind is float else kind) and not isinstance(v, bool)
            for v, kind in zip(value, kinds))
        value = tuple(kind(v) for v, kind in zip(value, kinds)) if ok else value
    elif origin is dict:
        ok = isinstance(value, dict)
    else:
        raise TypeError(f"RunConfig.{name}: no parser for {hint}")
    if not ok:
        raise ConfigError(f"{name} must be {_type_name(hint)}, got {value!r}")
    return value


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) is tuple:
        args = typing.get_args(hint)
        return "a list of integers" if args[-1] is Ellipsis and args[0] is int else f"a list of {len(args)} numbers"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(hint, "an object")


TUPLE_FIELDS = {"policy_hidden": int, "critic_hidden": int, "adam_betas": float}  # JSON lists -> tuples of these


def migrate_config_json(data: dict[str, Any]) -> dict[str, Any]:
    """A config.json (or checkpoint meta config) of an earlier version, in the current field names.

    Before CrossQ, one `hidden` list gave the widths of policy and critics alike.
    """
    data = dict(data)
    hidden = data.pop("hidden", None)
    if hidden is not None:
        data.setdefault("policy_hidden", hidden)
        data.setdefault("critic_hidden", hidden)
    return data


# Fields that change what is learned; `resume` refuses to change them.
ALGORITHM_FIELDS = (
    "env_id", "env_kwargs", "algo", "n_critics", "m_subset", "utd", "alpha", "dropout",
    "layer_norm", "policy_hidden", "critic_hidden", "lr", "batch_size", "buffer_size", "gamma", "tau",
    "start_steps", "seed", "eval_episodes", "precision", "adam_betas", "policy_delay", "batch_renorm",
    "renorm_warmup",
)
# Fields `resume` may change; they do not alter the learning trajectory.
RESUME_SAFE_FIELDS = ("steps", "device", "threads", "eval_every", "save_every", "keep",
                      "video_every", "log_every", "compile", "milestone_every", "kernels")


def format_alpha(alpha: Optional[float]) -> str:
    return "auto" if alpha is None else f"{alpha:g}"


def experiment_id(cfg: RunConfig) -> str:
    """Table 1 naming: SAC_alpha0.05, REDQ_alpha0.05_N5_G5_M2, DROQ_alphaauto, CROSSQ_alphaauto.

    A preset run with its own N, G, M keeps the short name; any override adds
    the _N_G_M suffix so two different configurations never share an id.
    REDQ always carries the suffix, as in the report. A preset's `id_fields`
    (CrossQ's widths, lr, policy delay and warm-up) are named where they
    differ from the preset: CROSSQ_alphaauto_critic2048x2048.
    """
    name = f"{cfg.algo.upper()}_alpha{format_alpha(cfg.alpha)}"
    preset = PRESETS[cfg.algo]
    shape_changed = (cfg.n_critics, cfg.utd, cfg.m_subset) != (preset.n_critics, preset.utd, preset.m_subset)
    if cfg.algo == "redq" or shape_changed:
        name += f"_N{cfg.n_critics}_G{cfg.utd}_M{cfg.m_subset}"
    for field_name in preset.id_fields:
        value = getattr(cfg, field_name)
        if value != _preset_value(preset, field_name):
            shown = "x".join(map(str, value)) if isinstance(value, tuple) else f"{value:g}"
            name += f"_{ID_LABELS[field_name]}{shown}"
    return name


def _preset_value(preset: Preset, field_name: str) -> Any:
    """The preset's value of a RunConfig field; the RunConfig default where the preset does not set it."""
    if hasattr(preset, field_name):
        return getattr(preset, field_name)
    return next(f.default for f in dataclasses.fields(RunConfig) if f.name == field_name)


def parse_widths(text: Optional[str], flag: str) -> Optional[tuple[int, ...]]:
    """'256,256' or '256x256' -> (256, 256); None stays None (not given)."""
    if text is None:
        return None
    try:
        return tuple(int(x) for x in str(text).replace("x", ",").split(",") if x.strip())
    except ValueError:
        raise ConfigError(f"{flag} expects comma-separated widths like 256,256, got {text!r}") from None


def parse_alpha(text: str | float | None) -> Optional[float]:
    """'auto' -> None (learned); a number -> that fixed temperature (> 0)."""
    if text is None:
        return None
    if isinstance(text, str) and text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ConfigError(f"--alpha must be a positive number or 'auto', got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"--alpha must be a positive number or 'auto', got {text!r}")
    return value


def parse_env_kwargs(pairs: list[str]) -> dict[str, Any]:
    """`key=value` strings to a dict; values parsed as JSON scalars when possible."""
    import json

    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--env-kwarg expects key=value, got {pair!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out[key.strip()] = value
    return out


def resolve_config(algo: str = "redq", **overrides: Any) -> RunConfig:
    """Apply the preset of `algo`, then the user's overrides, then validate.

    Overrides whose value is None are treated as "not given" (except `alpha`,
    which must be passed already parsed; pass alpha=None for auto).
    """
    algo = algo.lower()
    if algo not in PRESETS:
        raise ConfigError(f"unknown --algo {algo!r}; choose one of: {', '.join(PRESETS)}")
    preset = PRESETS[algo]
    base = {f.name: getattr(preset, f.name) for f in dataclasses.fields(Preset) if f.name != "id_fields"}
    base["algo"] = algo
    alpha_given = "alpha" in overrides
    alpha = overrides.pop("alpha", None)
    given = {k: v for k, v in overrides.items() if v is not None}
    hidden = given.pop("hidden", None)  # --hidden: the widths of policy and critics alike
    if hidden is not None:
        given.setdefault("policy_hidden", hidden)
        given.setdefault("critic_hidden", hidden)
    unknown = set(given) - {f.name for f in dataclasses.fields(RunConfig)}
    if unknown:
        raise ConfigError(f"unknown setting(s): {', '.join(sorted(unknown))}")
    cfg = RunConfig(**{**base, **given})
    if alpha_given:
        cfg.alpha = alpha
    for name in TUPLE_FIELDS:
        setattr(cfg, name, tuple(getattr(cfg, name)))
    validate(cfg)
    return cfg


def validate(cfg: RunConfig) -> None:
    def need(cond: bool, message: str) -> None:
        if not cond:
            raise ConfigError(message)

    for flag, value in (("--lr", cfg.lr), ("--gamma", cfg.gamma), ("--tau", cfg.tau), ("dropout", cfg.dropout),
                        ("--alpha", cfg.alpha if cfg.alpha is not None else 1.0)):
        need(math.isfinite(value), f"{flag} must be a finite number, got {value}")
    need(0 <= cfg.seed < 2**31, f"--seed must be in 0..{2**31 - 1}, got {cfg.seed}")
    # gymnasium imports the module named before a ':' in an id; a config.json from elsewhere must not pick one.
    need(":" not in cfg.env_id, f"env id {cfg.env_id!r} names a module to import; use a registered Gymnasium id")
    need(cfg.n_critics >= 1, f"-N (number of critics) must be at least 1, got {cfg.n_critics}")
    need(cfg.m_subset >= 1, f"-M (target subset size) must be at least 1, got {cfg.m_subset}")
    need(cfg.m_subset <= cfg.n_critics,
         f"-M ({cfg.m_subset}) cannot exceed -N ({cfg.n_critics}): the target takes M distinct critics out of N")
    need(cfg.utd >= 1, f"-G (updates per step) must be at least 1, got {cfg.utd}")
    need(cfg.steps > 0, f"--steps must be positive, got {cfg.steps}")
    need(cfg.alpha is None or cfg.alpha > 0, f"--alpha must be positive or 'auto', got {cfg.alpha}")
    need(cfg.batch_size >= 1, f"--batch-size must be at least 1, got {cfg.batch_size}")
    need(cfg.start_steps >= cfg.batch_size,
         f"--batch-size ({cfg.batch_size}) cannot exceed --start-steps ({cfg.start_steps}): "
         "the first update needs a full batch in the buffer")
    need(cfg.buffer_size >= cfg.start_steps,
         f"--buffer-size ({cfg.buffer_size}) must hold at least --start-steps ({cfg.start_steps}) transitions")
    need(0.0 < cfg.gamma <= 1.0, f"--gamma must be in (0, 1], got {cfg.gamma}")
    need(0.0 < cfg.tau <= 1.0, f"--tau must be in (0, 1], got {cfg.tau}")
    need(cfg.lr > 0, f"--lr must be positive, got {cfg.lr}")
    for flag, widths in (("--policy-hidden", cfg.policy_hidden), ("--critic-hidden", cfg.critic_hidden)):
        need(len(widths) >= 1 and all(h >= 1 for h in widths), f"{flag} must list positive layer widths, got {widths}")
    need(len(cfg.adam_betas) == 2 and all(0.0 <= b < 1.0 for b in cfg.adam_betas),
         f"adam_betas must be two numbers in [0, 1), got {cfg.adam_betas}")
    crossq = cfg.algo == "crossq"
    need(cfg.policy_delay >= 1, f"--policy-delay must be at least 1, got {cfg.policy_delay}")
    need(crossq or cfg.policy_delay == 1,
         f"--policy-delay applies to --algo crossq only ({cfg.algo} takes one policy step per environment step)")
    need(cfg.renorm_warmup >= 0, f"--renorm-warmup must be >= 0, got {cfg.renorm_warmup}")
    need(crossq or not cfg.batch_renorm, f"batch renormalization is implemented for --algo crossq only, not {cfg.algo}")
    need(not crossq or cfg.m_subset == cfg.n_critics,
         f"CrossQ's target takes the min over all N critics: -M ({cfg.m_subset}) must equal -N ({cfg.n_critics})")
    need(0.0 <= cfg.dropout < 1.0, f"dropout must be in [0, 1), got {cfg.dropout}")
    need(cfg.eval_every >= 0, f"--eval-every must be >= 0 (0 disables), got {cfg.eval_every}")
    need(cfg.eval_episodes >= 1, f"--eval-episodes must be at least 1, got {cfg.eval_episodes}")
    need(cfg.save_every >= 0, f"--save-every must be >= 0 (0: only the final checkpoint), got {cfg.save_every}")
    need(cfg.keep >= 1, f"--keep must be at least 1, got {cfg.keep}")
    need(cfg.milestone_every >= 0, f"--milestone-every must be >= 0 (0: none), got {cfg.milestone_every}")
    need(cfg.video_every >= 0, f"--video-every must be >= 0 (0 disables), got {cfg.video_every}")
    need(cfg.log_every >= 1, f"log interval must be at least 1, got {cfg.log_every}")
    need(cfg.device in ("auto", "cpu", "cuda") or cfg.device.startswith("cuda:"),
         f"--device must be auto, cpu or cuda, got {cfg.device!r}")
    need(cfg.threads >= 0, f"--threads must be >= 0, got {cfg.threads}")
    need(cfg.precision in ("fp32", "bf16"), f"--precision must be fp32 or bf16, got {cfg.precision!r}")
    need(cfg.kernels in KERNELS, f"--kernels must be one of {', '.join(KERNELS)}, got {cfg.kernels!r}")
    unsupported = fused_unsupported_reason(cfg) if cfg.kernels == "fused" else None
    need(unsupported is None, f"--kernels fused cannot run this configuration: {unsupported} (use auto or autograd)")
