"""What each RunConfig field's declared role means: which fields a resume may change, which make two runs
different, and the resume rule built on them.

A field's role is declared once, with `setting(resume=..., sweep=...)` (algo/declarations.py); these lists
and checks are read from the declarations, never written out by hand.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

from redq_cli.algo.config import RunConfig, check_field_types
from redq_cli.algo.declarations import AtResume, InSweep, spec_of
from redq_cli.algo.validation import validate
from redq_cli.errors import ConfigError


def fields_where(
    resume: Optional[AtResume] = None, sweep: Optional[InSweep] = None
) -> tuple[str, ...]:
    """RunConfig field names with that role at resume and/or in a sweep, in declaration order."""
    return tuple(
        f.name
        for f in dataclasses.fields(RunConfig)
        if (resume is None or spec_of(f).resume is resume)
        and (sweep is None or spec_of(f).sweep is sweep)
    )


# Fields that change what is learned; `resume` refuses to change them and a sweep compares them.
ALGORITHM_FIELDS = fields_where(resume=AtResume.FIXED)
# Fields `resume` may change; they do not alter the learning trajectory.
RESUME_SAFE_FIELDS = fields_where(resume=AtResume.SAFE)


def algorithm_differences(saved: dict[str, Any], cfg: RunConfig) -> list[str]:
    """The fields that change what is learned (ALGORITHM_FIELDS) whose value in `saved` differs from `cfg`'s.

    `saved` is a config record as config.json or a checkpoint holds it (`to_json()` form: lists, not
    tuples); a field the record lacks (it was written before the field existed) is not compared. The one
    "same run?" rule: resume against its checkpoint, a sweep against its run folders, the study's
    chapters, records against their copies.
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
