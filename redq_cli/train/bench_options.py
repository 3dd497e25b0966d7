"""`redq bench`'s options and the RunConfig they time; torch-free, so bad options fail before torch
loads.

The settings that shape the timed update (algo, -N/-M/-G, widths, precision, compile, device,
threads, batch size) are the RunConfig fields listed in BENCH_SETTINGS (algo/options_to_config.py);
`BenchOptions` takes them by those names, as `redq train` does, and adds bench's own: how long to
time and warm up, the pre-filled buffer, the seed, the 1M-buffer memory probe and the floor.
"""

from __future__ import annotations

from typing import Any

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.options_to_config import BENCH_SETTINGS, config_from_options, parse_options

BENCH_DEFAULTS = {"device": "cpu"}  # where bench's default differs from `redq train`'s


class BenchOptions:
    """What `redq bench` times: its own options plus RunConfig settings (None or absent: the
    preset's)."""

    def __init__(
        self,
        env: str = "bipedal",
        steps: int = 20,
        warmup: int = 3,
        prefill: int = 2000,
        seed: int = 0,
        rss_1m: bool = True,
        floor: bool = True,
        **settings: Any,
    ) -> None:
        unknown = sorted(set(settings) - set(BENCH_SETTINGS))
        if unknown:
            raise TypeError(
                f"BenchOptions takes {', '.join(BENCH_SETTINGS)} as settings, not "
                f"{', '.join(unknown)}"
            )
        self.env, self.steps, self.warmup, self.prefill = env, steps, warmup, prefill
        self.seed, self.rss_1m, self.floor = seed, rss_1m, floor
        self.settings = {**BENCH_DEFAULTS, **{k: v for k, v in settings.items() if v is not None}}

    def __repr__(self) -> str:
        own = dict(
            env=self.env,
            steps=self.steps,
            warmup=self.warmup,
            prefill=self.prefill,
            seed=self.seed,
            rss_1m=self.rss_1m,
            floor=self.floor,
        )
        return (
            f"BenchOptions({', '.join(f'{k}={v!r}' for k, v in {**own, **self.settings}.items())})"
        )


def bench_config(opts: BenchOptions) -> RunConfig:
    """The RunConfig of the timed run: a buffer pre-filled with `prefill` random transitions, then
    the steps."""
    if opts.steps < 1:
        raise ConfigError(f"--steps must be at least 1, got {opts.steps}")
    if opts.warmup < 0:
        raise ConfigError(f"--warmup must be >= 0, got {opts.warmup}")
    batch_size = opts.settings.get("batch_size") or RunConfig.batch_size
    prefill = max(opts.prefill, batch_size)
    return config_from_options(
        opts.env,
        **parse_options(opts.settings),
        start_steps=prefill,
        seed=opts.seed,
        buffer_size=prefill + opts.warmup + opts.steps + 1,
        steps=prefill + opts.warmup + opts.steps,
    )
