"""CrossQ's training speed beside SAC's and REDQ's, in one process and the same rounds.

    python bench/crossq_speed.py                      # LunarLander, the default learners below
    python bench/crossq_speed.py --seconds 1 --rounds 2 --out bench/results/crossq-speed-lunar

Every learner runs `redq bench`'s timed loop (redq_cli.train.bench: act, env step,
store, sample G minibatches, update) on its own pre-filled buffer. After an
untimed warm-up that also sizes each learner's share of a round (about
`--seconds` of work), the learners take turns in rounds, in a rotating order
(common.py's `in_rotating_rounds`), so a disturbance of the shared machine
hits all of them alike. Reported per learner: the median and the best round
of ms per env step (the unit that compares algorithms with different G) and
env steps/s, the analytic matrix-product GFLOP per env step, and its speed
relative to REDQ N=10 G=20's in the same precision, both as the median of
same-round ratios and as the ratio of best rounds. On a machine shared with
other work the best round is the least disturbed one and the better estimate
of what the step costs; docs/performance.md quotes the median.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import torch
from common import (
    in_rotating_rounds,
    log,
    make_parser,
    results_document,
    ring_buffer_size,
    same_round_speedup,
    write_json,
)

from redq_cli.algo.devices import pick_device
from redq_cli.algo.make_agent import make_agent
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, flops_per_update, time_steps
from redq_cli.train.machine import apply_runtime_settings

# name -> BenchOptions fields; each in fp32 and bf16
LEARNERS = {
    "SAC": dict(algo="sac"),
    "REDQ N5 G5": dict(algo="redq", n_critics=5, utd=5),
    "REDQ N10 G20": dict(algo="redq"),
    "CrossQ 2048": dict(algo="crossq", critic_hidden=(2048, 2048)),
    "CrossQ 1024": dict(algo="crossq", critic_hidden=(1024, 1024)),
}


def parse_args(argv=None):
    p = make_parser(__doc__)
    p.add_argument("--env", default="lunar", help="env alias or Gymnasium id [default: lunar]")
    p.add_argument("--precisions", default="fp32,bf16", help="comma list [default: fp32,bf16]")
    p.add_argument(
        "--learners",
        default=",".join(LEARNERS),
        help=f"comma list out of: {', '.join(LEARNERS)} [default: all]",
    )
    p.add_argument("--rounds", type=int, default=3, help="timing rounds [default: 3]")
    p.add_argument(
        "--seconds", type=float, default=2.0, help="timed work per learner per round [default: 2]"
    )
    p.add_argument(
        "--warmup", type=int, default=3, help="untimed env steps per learner first [default: 3]"
    )
    p.add_argument(
        "--threads", type=int, default=0, help="torch threads (0: torch's default) [default: 0]"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="write <out>.json and <out>.txt [default: none]"
    )
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    apply_runtime_settings(
        args.threads
    )  # as a training session does: timings without it would drop
    learners, loops, cfgs, steps, warmup_s = {}, {}, {}, {}, {}
    for precision in args.precisions.split(","):
        for base in args.learners.split(","):
            name = f"{base} {precision}"
            cfg = bench_config(
                BenchOptions(
                    env=args.env,
                    precision=precision,
                    threads=args.threads,
                    rss_1m=False,
                    **LEARNERS[base],
                )
            )
            cfg.buffer_size = ring_buffer_size(cfg)
            device = pick_device(cfg.device)
            torch.manual_seed(0)
            loops[name] = BenchLoop(cfg, device)
            learners[name] = make_agent(cfg, loops[name].obs_dim, loops[name].act_dim, device)
            log(f"warm-up {name}")
            warmup_s[name] = time_steps(learners[name], loops[name], args.warmup)
            steps[name] = max(2, round(args.seconds * args.warmup / warmup_s[name]))
            cfgs[name] = cfg
    jobs = {
        name: (lambda name=name: time_steps(learners[name], loops[name], steps[name]))
        for name in learners
    }
    times = in_rotating_rounds(
        jobs,
        args.rounds,
        after_round=lambda r, times: log(
            f"round {r + 1}/{args.rounds}: "
            + ", ".join(f"{n} {steps[n] / times[n][-1]:.1f}" for n in times)
            + " env steps/s"
        ),
    )
    per_step = {name: [t / steps[name] for t in times[name]] for name in times}
    rows = []
    for name, cfg in cfgs.items():
        loop = loops[name]
        reference = f"REDQ N10 G20 {cfg.precision}"
        row = {
            "learner": name,
            "algo": cfg.algo,
            "precision": cfg.precision,
            "N": cfg.n_critics,
            "G": cfg.utd,
            "critic_hidden": list(cfg.critic_hidden),
            "policy_hidden": list(cfg.policy_hidden),
            "env_steps_per_s": 1 / statistics.median(per_step[name]),
            "ms_per_env_step": 1000 * statistics.median(per_step[name]),
            "best_ms_per_env_step": 1000 * min(per_step[name]),
            "gflop_per_env_step": flops_per_update(cfg, loop.obs_dim, loop.act_dim) * cfg.utd / 1e9,
            "timed_steps_per_round": steps[name],
        }
        if reference in per_step:
            row["speedup_vs_redq_n10_g20"] = same_round_speedup(per_step[reference], per_step[name])
            row["best_speedup_vs_redq_n10_g20"] = min(per_step[reference]) / min(per_step[name])
        rows.append(row)
    settings = {
        "env_id": next(iter(cfgs.values())).env_id,
        "rounds": args.rounds,
        "seconds": args.seconds,
        "batch_size": 256,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "command": " ".join(
            ["python", "bench/crossq_speed.py", *(argv if argv is not None else sys.argv[1:])]
        ),
    }
    table = format_table(settings, rows)
    print(table)
    if args.out:
        write_json(args.out.with_suffix(".json"), results_document(settings, results=rows))
        args.out.with_suffix(".txt").write_text(table + "\n")
    return 0


def format_table(settings: dict, rows: list[dict]) -> str:
    lines = [
        f"{settings['env_id']}, {settings['threads']} threads, torch {settings['torch']}, "
        f"{settings['rounds']} rounds of ~{settings['seconds']:g} s per learner",
        f"{'':<20}{'median':>24}{'best round':>26}",
        f"{'learner':<20}{'ms/env step':>12}{'steps/s':>9}{'vs N10G20':>10}"
        f"{'ms/env step':>12}{'steps/s':>9}{'vs N10G20':>10}{'GFLOP/step':>12}",
    ]
    for row in rows:
        ratios = [
            row.get(key) for key in ("speedup_vs_redq_n10_g20", "best_speedup_vs_redq_n10_g20")
        ]
        shown = [f"{r:.2f}x" if r is not None else "-" for r in ratios]
        lines.append(
            f"{row['learner']:<20}{row['ms_per_env_step']:>12.1f}{row['env_steps_per_s']:>9.1f}"
            f"{shown[0]:>10}"
            f"{row['best_ms_per_env_step']:>12.1f}{1000 / row['best_ms_per_env_step']:>9.1f}"
            f"{shown[1]:>10}"
            f"{row['gflop_per_env_step']:>12.2f}"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
