"""What a run's training cost per env step depends on: the key its measured rate is kept under.

`redq sweep --dry-run` caches its probes under this key (sweep/estimate.py),
study/rates.py writes it beside each rate it measures, and `redq plot
--rates` finds a run's rate by it (analysis/rate_clock.py), so a rate
measured for one configuration serves every run that costs the same
(alpha's value, the seed and the step budget change nothing; a learned alpha does).
"""

from __future__ import annotations

import json

from redq_cli.algo.config import RunConfig
from redq_cli.algo.options_to_config import BENCH_SETTINGS

# Settings that change the update's cost beside bench's (algorithm, sizes, precision, ...): DroQ's
# critic layers, CrossQ's batch renormalization and policy delay.
COST_FIELDS = ("dropout", "layer_norm", "batch_renorm", "policy_delay")


def rate_key(cfg: RunConfig, threads: int) -> str:
    """The env, the update-shaping settings, whether alpha has its own step, and the threads per
    run."""
    data = cfg.to_json()
    shape = {
        name: data[name]
        for name in (*BENCH_SETTINGS, *COST_FIELDS)
        if name in data and name != "threads"
    }
    return json.dumps(
        {"env_id": cfg.env_id, **shape, "alpha_learned": cfg.alpha is None, "threads": threads},
        sort_keys=True,
    )
