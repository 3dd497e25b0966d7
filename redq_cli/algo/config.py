"""The resolved run configuration: `RunConfig`, its record in config.json, `resolve_config` and `validate`.

Everything a run needs to be reproduced lives in one `RunConfig`, written to
`config.json`. Each field also declares, with `setting(...)` (algo/declarations.py),
its help text, flags, help group, parser and its role at resume and in a
sweep: the command line's options and the resume and sweep lists are made
from these declarations. `resolve_config` turns user settings (possibly
partial) into a validated config; every rule it enforces raises
`ConfigError` with one line a user can act on. The presets live in
algo/presets.py; both are re-exported here.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from dataclasses import dataclass
from typing import Any, Optional

from redq_cli import __version__
from redq_cli.algo.declarations import (
    HIDDEN_SETS,
    AtResume,
    InSweep,
    format_alpha,
    parse_alpha,
    parse_env_kwargs,
    parse_widths,
    setting,
    spec_of,
)
from redq_cli.algo.presets import DEFAULT_RENORM_WARMUP, ID_LABELS, PRESETS, Preset, experiment_id
from redq_cli.algo.validation import validate
from redq_cli.checks import need_type
from redq_cli.errors import ConfigError, NewerFormat

__all__ = [
    "ConfigError",
    "DEFAULT_RENORM_WARMUP",
    "ID_LABELS",
    "PRESETS",
    "Preset",
    "RunConfig",
    "experiment_id",
    "format_alpha",
    "migrate_config_json",
    "parse_alpha",
    "parse_env_kwargs",
    "parse_widths",
    "resolve_config",
    "validate",
]

FIXED, SAFE, LABEL = AtResume.FIXED, AtResume.SAFE, AtResume.LABEL
AXIS, OWN, PASS, NONE = InSweep.AXIS, InSweep.OWN, InSweep.PASS, InSweep.NONE
FROM_ALGO = "from --algo"


@dataclass
class RunConfig:
    """Every hyperparameter of a run.

    The REDQ defaults follow the official REDQ code (N=10, M=2, G=20, lr 3e-4, batch 256, gamma 0.99,
    tau 0.005, 5000 random start steps) with two differences a reader comparing the two should know:
    a learned temperature aims at the target entropy -|A| (the official code looks the target up in a
    per-environment table), and the policy (and alpha) step comes after the G critic steps of an
    environment step, the paper's Algorithm 1 order (the official code steps the policy before the
    last of the G critic steps).
    """

    # --- environment ---
    env: str = setting(
        "lunar",
        resume=LABEL,
        sweep=AXIS,
        positional=True,
        panel="Environment",
        help="Env alias (lunar, bipedal, walker) or a Gymnasium id with Box actions.",
        axis_flag="--env",
        axis_help="Comma list of envs, e.g. lunar,bipedal.",
    )
    env_id: str = setting("LunarLander-v3", resume=FIXED, sweep=NONE)  # resolved from env
    env_kwargs: dict[str, Any] = setting(
        default_factory=dict,
        resume=FIXED,
        sweep=PASS,
        flags=("--env-kwarg",),
        multiple=True,
        parse=parse_env_kwargs,
        panel="Environment",
        default_text="none",
        help="Extra env constructor argument key=value (repeatable).",
    )
    # --- algorithm ---
    algo: str = setting(
        "redq",
        resume=FIXED,
        sweep=AXIS,
        flags=("--algo",),
        panel="Algorithm",
        bench=True,
        help="Preset: sac (N=M=2,G=1), redq (N=10,M=2,G=20), droq (N=M=2,G=20, dropout+LayerNorm), "
        "crossq (N=M=2,G=1, batch renorm, no target networks, policy delay 3).",
        axis_help="Comma list of presets (sac, redq, droq, crossq).",
    )
    n_critics: int = setting(
        10,
        resume=FIXED,
        sweep=AXIS,
        flags=("-N", "--n-critics"),
        panel="Algorithm",
        bench=True,
        default_text=FROM_ALGO,
        help="Number of critics N.",
        axis_help="Comma list of N.",
    )
    m_subset: int = setting(
        2,
        resume=FIXED,
        sweep=AXIS,
        flags=("-M", "--m-subset"),
        panel="Algorithm",
        bench=True,
        default_text=FROM_ALGO,
        help="Target-subset size M (M <= N).",
        axis_help="Comma list of M (a point with M > N refuses the sweep).",
    )
    utd: int = setting(
        20,
        resume=FIXED,
        sweep=AXIS,
        flags=("-G", "--utd"),
        panel="Algorithm",
        bench=True,
        default_text=FROM_ALGO,
        help="Critic updates per env step G.",
        axis_help="Comma list of G.",
    )
    # None: learned (auto) towards target entropy -|A|
    alpha: Optional[float] = setting(
        None,
        resume=FIXED,
        sweep=AXIS,
        flags=("--alpha",),
        parse=parse_alpha,
        show=format_alpha,
        none_means="auto",
        panel="Algorithm",
        default_text="auto",
        help="Entropy temperature: a positive number (fixed, as in the report) or 'auto' (learned, target "
        "entropy -|A|).",
        axis_help="Comma list of alphas, numbers or auto.",
    )
    dropout: float = setting(0.0, resume=FIXED, sweep=NONE)  # droq's, from the preset
    layer_norm: bool = setting(False, resume=FIXED, sweep=NONE)  # droq's, from the preset
    # config.json before CrossQ had one `hidden` for both
    policy_hidden: tuple[int, ...] = setting(
        (256, 256),
        resume=FIXED,
        sweep=PASS,
        flags=("--policy-hidden",),
        parse=parse_widths,
        panel="Networks",
        bench=True,
        default_text="256,256",
        help="Policy hidden widths (overrides --hidden for the policy).",
    )
    critic_hidden: tuple[int, ...] = setting(
        (256, 256),
        resume=FIXED,
        sweep=PASS,
        flags=("--critic-hidden",),
        parse=parse_widths,
        panel="Networks",
        bench=True,
        default_text="256,256; crossq 1024,1024 (the paper: 2048,2048)",
        help="Critic hidden widths (overrides --hidden for the critics).",
    )
    lr: float = setting(
        3e-4,
        resume=FIXED,
        sweep=PASS,
        flags=("--lr",),
        panel="Algorithm",
        default_text="3e-4; crossq 1e-3",
        help="Adam learning rate for policy, critics and alpha.",
    )
    adam_betas: tuple[float, float] = setting(
        (0.9, 0.999), resume=FIXED, sweep=NONE
    )  # from the preset
    # crossq only: critic steps per policy step (the others: one per env step)
    policy_delay: int = setting(
        1,
        resume=FIXED,
        sweep=PASS,
        flags=("--policy-delay",),
        panel="Algorithm",
        only_for=("crossq",),
        default_text="3",
        help="crossq: critic steps per policy and alpha step.",
    )
    batch_renorm: bool = setting(False, resume=FIXED, sweep=NONE)  # crossq only, from the preset
    renorm_warmup: int = setting(
        DEFAULT_RENORM_WARMUP,
        resume=FIXED,
        sweep=PASS,
        flags=("--renorm-warmup",),
        panel="Algorithm",
        only_for=("crossq",),
        default_text=str(DEFAULT_RENORM_WARMUP),
        help="crossq: training-mode calls of each batch-renorm layer with plain batch statistics before "
        "renormalizing.",
    )
    batch_size: int = setting(
        256,
        resume=FIXED,
        sweep=PASS,
        flags=("--batch-size",),
        panel="Training",
        bench=True,
        help="Minibatch size.",
    )
    buffer_size: int = setting(
        1_000_000,
        resume=FIXED,
        sweep=PASS,
        flags=("--buffer-size",),
        panel="Training",
        help="Replay buffer capacity (transitions).",
    )
    gamma: float = setting(
        0.99,
        resume=FIXED,
        sweep=PASS,
        flags=("--gamma",),
        panel="Algorithm",
        help="Discount factor.",
    )
    # polyak: target <- (1 - tau) * target + tau * online (rho = 0.995)
    tau: float = setting(
        0.005,
        resume=FIXED,
        sweep=PASS,
        flags=("--tau",),
        panel="Algorithm",
        help="Polyak rate: target <- (1-tau) target + tau online (rho = 1 - tau).",
    )
    start_steps: int = setting(
        5000,
        resume=FIXED,
        sweep=PASS,
        flags=("--start-steps",),
        panel="Training",
        help="Uniform random actions before the first update.",
    )
    # --- schedule ---
    steps: int = setting(
        200_000,
        resume=SAFE,
        sweep=OWN,
        flags=("--steps",),
        panel="Training",
        default_text="200000 lunar, 500000 bipedal, 100000 other",
        help="Total environment steps.",
    )
    seed: int = setting(
        0,
        resume=FIXED,
        sweep=AXIS,
        flags=("--seed",),
        panel="Training",
        axis_flag="--seeds",
        help="Seeds torch, numpy, env resets and random actions.",
        axis_help="Seeds: a range 0-3, a list 0,5,9 or both 0-2,7.",
    )
    eval_every: int = setting(
        5000,
        resume=SAFE,
        sweep=PASS,
        flags=("--eval-every",),
        panel="Evaluation and checkpoints",
        help="Deterministic evaluation every K steps (0: never).",
    )
    eval_episodes: int = setting(
        5,
        resume=FIXED,
        sweep=PASS,
        flags=("--eval-episodes",),
        panel="Evaluation and checkpoints",
        help="Episodes per evaluation.",
    )
    save_every: int = setting(
        10_000,
        resume=SAFE,
        sweep=PASS,
        flags=("--save-every",),
        panel="Evaluation and checkpoints",
        help="Checkpoint every K steps (0: only at the end).",
    )
    keep: int = setting(
        3,
        resume=SAFE,
        sweep=PASS,
        flags=("--keep",),
        panel="Evaluation and checkpoints",
        help="Checkpoints kept (latest and best are never removed).",
    )
    # checkpoints at multiples of this are never rotated away (0: none)
    milestone_every: int = setting(
        0,
        resume=SAFE,
        sweep=PASS,
        flags=("--milestone-every",),
        panel="Evaluation and checkpoints",
        help="Also checkpoint at every multiple of K steps and keep those for good, beyond --keep "
        "(for `render --checkpoints`; 0: none).",
    )
    video_every: int = setting(
        0,
        resume=SAFE,
        sweep=PASS,
        flags=("--video-every",),
        panel="Evaluation and checkpoints",
        help="Record an evaluation episode mp4 every K steps (0: never).",
    )
    log_every: int = setting(
        1000, resume=SAFE, sweep=NONE
    )  # env steps between scalar read-outs (host syncs)
    # --- execution ---
    device: str = setting(
        "auto",
        resume=SAFE,
        sweep=PASS,
        flags=("--device",),
        panel="Execution",
        bench=True,
        help="auto (CUDA if present), cpu or cuda.",
    )
    threads: int = setting(
        0,
        resume=SAFE,
        sweep=OWN,
        flags=("--threads",),
        panel="Execution",
        bench=True,
        help="torch CPU threads (0: automatic: one thread or all cores, whichever "
        "trains faster on this machine now, measured as it trains).",
    )
    precision: str = setting(
        "fp32",
        resume=FIXED,
        sweep=PASS,
        flags=("--precision",),
        panel="Execution",
        bench=True,
        help="fp32 or bf16 (hidden-layer matmuls in bf16; fp32 weights, output layers, targets and losses).",
    )
    compile: bool = setting(
        False,
        resume=SAFE,
        sweep=PASS,
        flags=("--compile/--no-compile",),
        panel="Execution",
        bench=True,
        help="torch.compile the update.",
    )
    # Which implementation of the same update runs (algo/kernels/); the one that ran is recorded in status.json.
    kernels: str = setting(
        "auto",
        resume=SAFE,
        sweep=PASS,
        flags=("--kernels",),
        panel="Execution",
        bench=True,
        help="The update's implementation: fused (hand-written kernels, tested equal to autograd), autograd "
        "(plain autograd), compiled (the whole update torch.compile'd, crossq included; fp32), sparse-dropout (droq: "
        "dropout masks drawn as dropped positions), fastest-matmul (each product on oneDNN or MKL, "
        "as measured fastest on this CPU; fp32) or auto (fused where it supports the run: not droq, "
        "crossq or --compile).",
    )

    @property
    def alpha_auto(self) -> bool:
        return self.alpha is None

    @property
    def experiment_id(self) -> str:
        return experiment_id(self)

    def to_json(self) -> dict[str, Any]:
        data = {
            name: list(value) if isinstance(value, tuple) else value  # JSON has lists, not tuples
            for name, value in dataclasses.asdict(self).items()
        }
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
        except NewerFormat as exc:
            raise NewerFormat(f"{source}: {exc}") from None

    @classmethod
    def _from_json(cls, data: Any) -> "RunConfig":
        if not isinstance(data, dict):
            raise ConfigError(f"expected a JSON object, got {type(data).__name__}")
        if "hidden" in data and {"policy_hidden", "critic_hidden"} & set(data):
            raise ConfigError(
                "both the old key hidden and its successors policy_hidden/critic_hidden"
            )
        data = migrate_config_json(data)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(fields) - RECORD_KEYS
        if unknown:
            written_by = newer_writer(data)
            if written_by:
                raise NewerFormat(
                    f"it was written by redq-cli {written_by}, newer than this {__version__} "
                    f"(unknown key(s) {', '.join(sorted(unknown))}); upgrade redq-cli to use this run"
                )
            raise ConfigError(f"unknown key(s) {', '.join(sorted(unknown))}")
        hints = typing.get_type_hints(cls)
        kwargs = {
            name: need_type(data[name], hints[name], name, ConfigError)
            for name in fields
            if name in data
        }
        cfg = cls(**kwargs)
        if cfg.algo not in PRESETS:
            raise ConfigError(f"unknown algo {cfg.algo!r}")
        validate(cfg)
        return cfg


def newer_writer(data: dict[str, Any]) -> Optional[str]:
    """The redq-cli version recorded in a config.json (`versions`) when it is newer than this one, else None."""
    recorded = (
        data.get("versions", {}).get("redq-cli") if isinstance(data.get("versions"), dict) else None
    )

    def parts(text: Any) -> Optional[tuple[int, ...]]:
        numbers = str(text).split("+")[0].split(".")
        return (
            tuple(int(n) for n in numbers)
            if all(n.isascii() and n.isdigit() for n in numbers)
            else None
        )

    mine, theirs = parts(__version__), parts(recorded)
    return str(recorded) if mine and theirs and theirs > mine else None


# Keys config.json holds beside the fields: derived or provenance, never read back into a RunConfig.
RECORD_KEYS = {"experiment_id", "command", "versions", "created_at", "resume_overrides"}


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


def require_specs(config_class: type) -> None:
    """A field declared without setting(...) would have no flag, help or role: say so at import, by name."""
    bare = [f.name for f in dataclasses.fields(config_class) if spec_of(f) is None]
    if bare:
        raise TypeError(
            f"RunConfig field(s) {', '.join(bare)} declared without setting(...): give each its "
            "roles at resume and in a sweep (and its flag and help), see algo/declarations.py"
        )


require_specs(RunConfig)
FIELD_SPECS = {
    f.name: spec_of(f) for f in dataclasses.fields(RunConfig)
}  # field name -> its declaration


def resolve_config(algo: str = "redq", **overrides: Any) -> RunConfig:
    """Apply the preset of `algo`, then the user's overrides, then validate.

    Overrides whose value is None are treated as "not given", except for a field whose declaration
    says what None means (`none_means`: alpha=None is auto); values are passed already parsed. A list
    for a tuple field becomes the tuple (check_field_types).
    """
    algo = algo.lower()
    if algo not in PRESETS:
        raise ConfigError(f"unknown --algo {algo!r}; choose one of: {', '.join(PRESETS)}")
    base = {**PRESETS[algo].settings(), "algo": algo}
    given = {k: v for k, v in overrides.items() if v is not None or _none_is_a_value(k)}
    hidden = given.pop("hidden", None)  # --hidden: the widths of policy and critics alike
    if hidden is not None:
        for name in HIDDEN_SETS:
            given.setdefault(name, hidden)
    unknown = set(given) - {f.name for f in dataclasses.fields(RunConfig)}
    if unknown:
        raise ConfigError(f"unknown setting(s): {', '.join(sorted(unknown))}")
    cfg = RunConfig(**{**base, **given})
    check_field_types(cfg)
    validate(cfg)
    return cfg


def _none_is_a_value(name: str) -> bool:
    spec = FIELD_SPECS.get(name)
    return spec is not None and bool(spec.none_means)


@functools.lru_cache(maxsize=None)
def _field_hints() -> dict[str, Any]:
    """RunConfig's field types, resolved once: resolving them per config cost a 10,000-run sweep
    plan seconds."""
    return typing.get_type_hints(RunConfig)


def check_field_types(cfg: RunConfig) -> None:
    """Every field of the type it is declared with (the rule config.json is read by), so a value from the
    Python API (steps=300.5, seed='3', n_critics=True) is a ConfigError, never a config written and then
    called damaged by every later command."""
    hints = _field_hints()
    for f in dataclasses.fields(RunConfig):
        setattr(cfg, f.name, need_type(getattr(cfg, f.name), hints[f.name], f.name, ConfigError))
