"""The study's rate files: seconds per step of each of its configurations, measured side by side.

The study's wall-clock findings compare configurations whose runs trained on
different machines and days; this script gives them one clock: each distinct
configuration of the study's plan on --env (study/plans/<env>.toml) is timed
with the probe `redq sweep --dry-run` uses (sweep/estimate.py: the trainer's per-step work on a
pre-filled buffer, in a child process), --side-by-side copies at once (what
a sweep's workers do to each other), in rotating rounds so a disturbance of
the machine hits each alike. The median rate per configuration is written
to docs/results/<env>/rates-<cpu>.json with the CPU, the load before and
after, the threads and the commit, and beside it each finished record's
predicted training hours (its steps after the random warm-up over the rate)
against the hours it measured, with the error on records of the same CPU.

    python study/rates.py --env lunar --rounds 3 --side-by-side 2
Stop a running study first (SIGTERM to its sweep; the same command resumes it). `redq plot --rates
FILE` and `redq records progress --rates FILE` read what it writes
(redq_cli/analysis/rate_clock.py). It shares bench/common.py's timing helpers (rotating rounds, the
results document).
"""

from __future__ import annotations

import os
import re
import statistics
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from redq_cli.algo.cost import rate_key
from redq_cli.analysis.listing import load_runs
from redq_cli.analysis.rate_clock import RateClock, hours_check
from redq_cli.sweep.estimate import cpu_name, measure_rate
from redq_cli.sweep.plan import load_plan, plan_configs

STUDY = Path(__file__).resolve().parent
sys.path.insert(0, str(STUDY.parent / "bench"))
import common  # noqa: E402  (bench/common.py)


def distinct_configs(env: str, threads: int) -> dict[str, object]:
    """One RunConfig per distinct cost (algo/cost.rate_key), named by its first run's experiment
    id."""
    found: dict[str, object] = {}
    for cfg in plan_configs(load_plan(STUDY / "plans" / f"{env}.toml"), None, {}):
        found.setdefault(rate_key(cfg, threads), cfg)
    return {cfg.experiment_id: cfg for cfg in found.values()}


def side_by_side(cfg, threads: int, copies: int) -> float:
    """The mean rate of `copies` probes of `cfg` run at once."""
    with ThreadPoolExecutor(copies) as pool:
        rates = list(pool.map(lambda _: measure_rate(cfg, threads), range(copies)))
    return statistics.fmean(rates)


def predictions(records: Path, clock: RateClock) -> list[dict]:
    """Each finished record's hours on `clock` beside the hours it measured, with the error where it
    trained on the clock's CPU alone: rate_clock.hours_check, the table `redq plot --rates`
    prints."""
    finished = (
        [run for run in load_runs([records]) if run.state == "finished"] if records.is_dir() else []
    )
    return hours_check([clock.retime(run) for run in finished], clock)


if __name__ == "__main__":
    p = common.make_parser(__doc__)
    p.add_argument(
        "--env",
        default="lunar",
        choices=["lunar", "bipedal"],
        help="the study's env [default: lunar]",
    )
    p.add_argument("--rounds", type=int, default=3, help="rotating rounds [default: 3]")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads per run, as the study's sweep [default: 1]",
    )
    p.add_argument(
        "--side-by-side",
        type=int,
        default=2,
        help="probes at once, as the sweep's workers [default: 2]",
    )
    args = p.parse_args()
    configs = distinct_configs(args.env, args.threads)
    load_before = os.getloadavg()
    results = common.in_rotating_rounds(
        {
            exp_id: (lambda cfg=cfg: side_by_side(cfg, args.threads, args.side_by_side))
            for exp_id, cfg in configs.items()
        },
        args.rounds,
        lambda r, res: common.log(
            f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.1f}" for k, v in res.items())
        ),
    )
    medians = {k: statistics.median(v) for k, v in results.items()}
    cpu = cpu_name()
    out_dir = common.ROOT / "docs" / "results" / args.env
    doc = common.results_document(
        {
            "env": args.env,
            "rounds": args.rounds,
            "threads": args.threads,
            "side_by_side": args.side_by_side,
            "cpu": cpu,
            "load_before": load_before,
            "load_after": os.getloadavg(),
        },
        env_steps_per_s={k: {"median": medians[k], "rounds": results[k]} for k in results},
        seconds_per_step={k: 1.0 / v for k, v in medians.items()},
        rate_keys={k: rate_key(cfg, args.threads) for k, cfg in configs.items()},
    )  # what `redq plot --rates` matches
    slug = re.sub(r"[^A-Za-z0-9]+", "-", cpu).strip("-").lower()
    rate_file = out_dir / f"rates-{slug}.json"
    doc["predicted_vs_measured"] = predictions(
        out_dir / "runs", RateClock.from_document(doc, rate_file.name)
    )
    print(common.write_json(rate_file, doc))
