"""Seconds per step of every configuration of a study, measured side by side on one machine in one go.

The study's wall-clock findings compare configurations whose runs trained on
different machines and days; this script gives them one clock: each distinct
configuration of the study on --env is timed with the probe `redq sweep
--dry-run` uses (sweep/estimate.py: the trainer's per-step work on a
pre-filled buffer, in a child process), --side-by-side copies at once (what
a sweep's workers do to each other), in rotating rounds so a disturbance of
the machine hits each alike. The median rate per configuration is written
to docs/results/<env>/rates-<cpu>.json with the CPU, the load before and
after, the threads and the commit, and beside it each finished record's
predicted training hours (its steps after the random warm-up over the rate)
against the hours it measured, with the error on records of the same CPU.

    python bench/study_rates.py --env lunar --rounds 3 --side-by-side 2
Stop a running study first (SIGTERM to its sweep; the same command resumes it).
"""

from __future__ import annotations

import json
import os
import re
import statistics
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import common
from redq_cli.runs.folders import default_run_name
from redq_cli.algo.cost import rate_key
from redq_cli.sweep.estimate import cpu_name, measure_rate
from redq_cli.sweep.grid import preset_configs


def distinct_configs(env: str, threads: int) -> dict[str, object]:
    """One RunConfig per distinct cost (algo/cost.rate_key), named by its first run's experiment id."""
    found: dict[str, object] = {}
    for cfg in preset_configs("study", [env], None, {}):
        found.setdefault(rate_key(cfg, threads), cfg)
    return {cfg.experiment_id: cfg for cfg in found.values()}


def side_by_side(cfg, threads: int, copies: int) -> float:
    """The mean rate of `copies` probes of `cfg` run at once."""
    with ThreadPoolExecutor(copies) as pool:
        rates = list(pool.map(lambda _: measure_rate(cfg, threads), range(copies)))
    return statistics.fmean(rates)


def predictions(env: str, records: Path, configs: dict[str, object], medians: dict[str, float], threads: int,
                cpu: str) -> list[dict]:
    """Each finished record's predicted hours at the measured rate, beside the hours it measured."""
    by_key = {rate_key(cfg, threads): medians[exp_id] for exp_id, cfg in configs.items()}
    rows = []
    for cfg in preset_configs("study", [env], None, {}):
        status_file = records / default_run_name(cfg) / "status.json"
        if not status_file.is_file():
            continue
        status = json.loads(status_file.read_text())
        if status.get("state") != "finished":
            continue
        cpus = sorted({str((s.get("machine") or {}).get("cpu")) for s in status.get("sessions", [])})
        predicted = (cfg.steps - cfg.start_steps) / by_key[rate_key(cfg, threads)] / 3600
        measured = status["train_time_s"] / 3600
        rows.append({"run": default_run_name(cfg), "cpus": cpus, "predicted_hours": round(predicted, 3),
                     "measured_hours": round(measured, 3),
                     "error": round(predicted / measured - 1, 3) if cpus == [cpu] else None})
    return rows


if __name__ == "__main__":
    p = common.make_parser(__doc__)
    p.add_argument("--env", default="lunar", choices=["lunar", "bipedal"], help="the study's env [default: lunar]")
    p.add_argument("--rounds", type=int, default=3, help="rotating rounds [default: 3]")
    p.add_argument("--threads", type=int, default=1, help="torch threads per run, as the study's sweep [default: 1]")
    p.add_argument("--side-by-side", type=int, default=2, help="probes at once, as the sweep's workers [default: 2]")
    args = p.parse_args()
    configs = distinct_configs(args.env, args.threads)
    load_before = os.getloadavg()
    results = common.in_rotating_rounds(
        {exp_id: (lambda cfg=cfg: side_by_side(cfg, args.threads, args.side_by_side)) for exp_id, cfg in configs.items()},
        args.rounds, lambda r, res: common.log(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.1f}" for k, v in res.items())))
    medians = {k: statistics.median(v) for k, v in results.items()}
    cpu = cpu_name()
    out_dir = common.ROOT / "docs" / "results" / args.env
    doc = common.results_document(
        {"env": args.env, "rounds": args.rounds, "threads": args.threads, "side_by_side": args.side_by_side,
         "cpu": cpu, "load_before": load_before, "load_after": os.getloadavg()},
        env_steps_per_s={k: {"median": medians[k], "rounds": results[k]} for k in results},
        seconds_per_step={k: 1.0 / v for k, v in medians.items()},
        rate_keys={k: rate_key(cfg, args.threads) for k, cfg in configs.items()},  # what `redq plot --rates` matches
        predicted_vs_measured=predictions(args.env, out_dir / "runs", configs, medians, args.threads, cpu))
    slug = re.sub(r"[^A-Za-z0-9]+", "-", cpu).strip("-").lower()
    print(common.write_json(out_dir / f"rates-{slug}.json", doc))
