"""The rules a resolved RunConfig must meet; each broken rule is one ConfigError naming the flag to
change."""

from __future__ import annotations

import math
from functools import partial
from typing import Any

from redq_cli import checks
from redq_cli.algo.kernel_choice import KERNELS, unsupported_reason
from redq_cli.errors import ConfigError

# More threads than any machine has cores; torch.set_num_threads crashes the process on huge counts,
# so the count is refused before torch sees it.
MAX_THREADS = 1024


def validate(cfg: Any) -> None:
    """Every rule a RunConfig must meet, each a one-line ConfigError naming the flag to change."""
    need = partial(
        checks.need, error=ConfigError
    )  # need(condition, message): the rule's one-line ConfigError

    for flag, value in (
        ("--lr", cfg.lr),
        ("--gamma", cfg.gamma),
        ("--tau", cfg.tau),
        ("dropout", cfg.dropout),
        ("--alpha", cfg.alpha if cfg.alpha is not None else 1.0),
    ):
        need(math.isfinite(value), f"{flag} must be a finite number, got {value}")
    need(0 <= cfg.seed < 2**31, f"--seed must be in 0..{2**31 - 1}, got {cfg.seed}")
    # gymnasium imports the module named before a ':' in an id; a config.json from elsewhere must
    # not pick one.
    need(
        ":" not in cfg.env_id,
        f"env id {cfg.env_id!r} names a module to import; use a registered Gymnasium id",
    )
    need(cfg.n_critics >= 1, f"-N (number of critics) must be at least 1, got {cfg.n_critics}")
    need(cfg.m_subset >= 1, f"-M (target subset size) must be at least 1, got {cfg.m_subset}")
    need(
        cfg.m_subset <= cfg.n_critics,
        f"-M ({cfg.m_subset}) cannot exceed -N ({cfg.n_critics}): the target takes M distinct "
        "critics out of N",
    )
    need(cfg.utd >= 1, f"-G (updates per step) must be at least 1, got {cfg.utd}")
    need(cfg.steps > 0, f"--steps must be positive, got {cfg.steps}")
    need(cfg.alpha is None or cfg.alpha > 0, f"--alpha must be positive or 'auto', got {cfg.alpha}")
    need(cfg.batch_size >= 1, f"--batch-size must be at least 1, got {cfg.batch_size}")
    need(
        cfg.start_steps >= cfg.batch_size,
        f"--batch-size ({cfg.batch_size}) cannot exceed --start-steps ({cfg.start_steps}): "
        "the first update needs a full batch in the buffer",
    )
    need(
        cfg.buffer_size >= cfg.start_steps,
        f"--buffer-size ({cfg.buffer_size}) must hold at least --start-steps ({cfg.start_steps}) "
        "transitions",
    )
    need(0.0 < cfg.gamma <= 1.0, f"--gamma must be in (0, 1], got {cfg.gamma}")
    need(0.0 < cfg.tau <= 1.0, f"--tau must be in (0, 1], got {cfg.tau}")
    need(cfg.lr > 0, f"--lr must be positive, got {cfg.lr}")
    for flag, widths in (
        ("--policy-hidden", cfg.policy_hidden),
        ("--critic-hidden", cfg.critic_hidden),
    ):
        need(
            len(widths) >= 1 and all(h >= 1 for h in widths),
            f"{flag} must list positive layer widths, got {widths}",
        )
    need(
        len(cfg.adam_betas) == 2 and all(0.0 <= b < 1.0 for b in cfg.adam_betas),
        f"adam_betas must be two numbers in [0, 1), got {cfg.adam_betas}",
    )
    crossq = cfg.algo == "crossq"
    need(cfg.policy_delay >= 1, f"--policy-delay must be at least 1, got {cfg.policy_delay}")
    need(
        crossq or cfg.policy_delay == 1,
        f"--policy-delay applies to --algo crossq only ({cfg.algo} takes one policy step per "
        "environment step)",
    )
    need(cfg.renorm_warmup >= 0, f"--renorm-warmup must be >= 0, got {cfg.renorm_warmup}")
    need(
        crossq or not cfg.batch_renorm,
        f"batch renormalization is implemented for --algo crossq only, not {cfg.algo}",
    )
    need(
        not crossq or cfg.m_subset == cfg.n_critics,
        f"CrossQ's target takes the min over all N critics: -M ({cfg.m_subset}) must equal -N "
        f"({cfg.n_critics})",
    )
    need(0.0 <= cfg.dropout < 1.0, f"dropout must be in [0, 1), got {cfg.dropout}")
    need(cfg.eval_every >= 0, f"--eval-every must be >= 0 (0 disables), got {cfg.eval_every}")
    need(cfg.eval_episodes >= 1, f"--eval-episodes must be at least 1, got {cfg.eval_episodes}")
    need(
        cfg.save_every >= 0,
        f"--save-every must be >= 0 (0: only the final checkpoint), got {cfg.save_every}",
    )
    need(cfg.keep >= 1, f"--keep must be at least 1, got {cfg.keep}")
    need(
        cfg.milestone_every >= 0,
        f"--milestone-every must be >= 0 (0: none), got {cfg.milestone_every}",
    )
    need(cfg.video_every >= 0, f"--video-every must be >= 0 (0 disables), got {cfg.video_every}")
    need(cfg.log_every >= 1, f"log interval must be at least 1, got {cfg.log_every}")
    need(
        cfg.device in ("auto", "cpu", "cuda") or cfg.device.startswith("cuda:"),
        f"--device must be auto, cpu or cuda, got {cfg.device!r}",
    )
    need(
        0 <= cfg.threads <= MAX_THREADS,
        f"--threads must be in 0..{MAX_THREADS} (0: automatic), got {cfg.threads}",
    )
    need(
        cfg.precision in ("fp32", "bf16"),
        f"--precision must be fp32 or bf16, got {cfg.precision!r}",
    )
    need(
        cfg.kernels in KERNELS,
        f"--kernels must be one of {', '.join(KERNELS)}, got {cfg.kernels!r}",
    )
    unsupported = unsupported_reason(cfg.kernels, cfg)
    need(
        unsupported is None,
        f"--kernels {cfg.kernels} cannot run this configuration: {unsupported} (use auto or "
        "autograd)",
    )
