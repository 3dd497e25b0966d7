"""Which settings change what is learned and which a resume may change, and the "same run?" rule
and the resume rule built on them.

A new field changes what is learned unless it is listed here: resume refuses to change it and a
sweep compares it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from redq_cli.algo.config import RunConfig, check_field_types, field_names
from redq_cli.algo.validation import validate
from redq_cli.errors import ConfigError

# Fields `resume` may change: when things happen, or how the same update is computed (device,
# threads, compile, kernels: other rounding), never what is learned.
RESUME_SAFE_FIELDS = (
    "steps",
    "eval_every",
    "save_every",
    "keep",
    "milestone_every",
    "video_every",
    "log_every",
    "device",
    "threads",
    "compile",
    "kernels",
)
# Fixed, but only how the user named another field (env as typed: env_id and env_kwargs are
# compared).
LABEL_FIELDS = ("env",)
# Fields that change what is learned; `resume` refuses to change them and a sweep compares them.
ALGORITHM_FIELDS = tuple(
    name for name in field_names() if name not in RESUME_SAFE_FIELDS + LABEL_FIELDS
)


def algorithm_differences(saved: dict[str, Any], cfg: RunConfig) -> list[str]:
    """The fields that change what is learned (ALGORITHM_FIELDS) whose value in `saved` differs
    from `cfg`'s.

    `saved` is a config record as config.json or a checkpoint holds it (`to_json()` form: lists,
    not tuples); a field the record lacks (it was written before the field existed) is not
    compared. The one "same run?" rule: resume against its checkpoint, a sweep against its run
    folders, the study's chapters, records against their copies.
    """
    current = cfg.to_json()
    return [name for name in ALGORITHM_FIELDS if name in saved and saved[name] != current[name]]


def resume_config(saved: RunConfig, overrides: dict[str, Any]) -> RunConfig:
    """Apply the safe overrides of `redq resume`; refuse anything that changes the algorithm."""
    refused = [k for k, v in overrides.items() if v is not None and k not in RESUME_SAFE_FIELDS]
    if refused:
        raise ConfigError(
            f"resume cannot change {', '.join(refused)}: it would change the algorithm "
            f"(allowed: {', '.join(RESUME_SAFE_FIELDS)})"
        )
    cfg = dataclasses.replace(saved, **{k: v for k, v in overrides.items() if v is not None})
    check_field_types(cfg)
    validate(cfg)
    return cfg
