"""The whole-update implementation (algo/kernels/compiled_update.py) beside the existing ones, same rounds.

    python bench/whole_update.py --algo sac --steps 100 --threads 1
    python bench/whole_update.py --algo droq --steps 5 --threads 1 --rounds 5

Learners, each through redq_cli.train.bench.BenchLoop (act, env step, store, sample G minibatches,
update) on LunarLander: `auto` (the default implementation: fused for SAC/REDQ, autograd for DroQ),
`autograd` (the reference), `whole-eager` (WholeUpdate without compile: written-out Adam, autograd.grad)
and `whole-compiled` (WholeUpdate through torch.compile; its compile lands in the untimed warm-up).
Printed: env steps/s per learner (median over rounds) and the median of per-round ratios to `auto`.
"""

from __future__ import annotations

import json
import statistics

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import torch

from common import (add_learner_args, add_timing_args, default_steps, in_rotating_rounds, log, make_parser,
                    results_document, same_round_speedup)
from redq_cli.algo.make_agent import make_agent
from redq_cli.algo.kernels.compiled_update import WholeUpdate
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, time_steps
from redq_cli.train.session import apply_runtime_settings

LEARNERS = ("auto", "autograd", "whole-eager", "whole-compiled")


class Driven:
    """An agent whose `update` is a WholeUpdate, for BenchLoop (which calls act and update)."""

    def __init__(self, agent, compile: bool) -> None:
        self.act, self.update = agent.act, WholeUpdate(agent, compile=compile)


def main(argv=None) -> int:
    p = make_parser(__doc__)
    add_learner_args(p, env="lunar", algos=("sac", "droq", "redq"), precision=False)
    add_timing_args(p, rounds=5)
    p.add_argument("--warmup", type=int, default=3, help="untimed env steps per learner [default: 3]")
    p.add_argument("--learners", default=",".join(LEARNERS), help=f"comma list of {', '.join(LEARNERS)}")
    args = p.parse_args(argv)
    names = args.learners.split(",")
    steps = args.steps or default_steps(20 if args.algo == "droq" else (args.G or 1))

    def config(kernels: str):
        return bench_config(BenchOptions(env=args.env, algo=args.algo, n_critics=args.N, m_subset=args.M,
                                         utd=args.G, threads=args.threads, kernels=kernels, rss_1m=False,
                                         steps=1000, warmup=0))

    cfg = config("auto")
    apply_runtime_settings(cfg.threads)
    device = torch.device("cpu")
    loop = BenchLoop(cfg, device)
    learners = {}
    for name in names:
        torch.manual_seed(0)
        agent = make_agent(config("auto" if name == "auto" else "autograd"), loop.obs_dim, loop.act_dim, device)
        learners[name] = agent if name in ("auto", "autograd") else Driven(agent, compile=name == "whole-compiled")
        log(f"warm-up {name}")
        time_steps(learners[name], loop, args.warmup)
    jobs = {name: (lambda learner=learner: time_steps(learner, loop, steps)) for name, learner in learners.items()}
    times = in_rotating_rounds(jobs, args.rounds, lambda r, res: log(
        f"round {r + 1}: " + ", ".join(f"{n} {steps / v[-1]:.1f}/s" for n, v in res.items())))
    rows = {name: {"env_steps_per_s": round(steps / statistics.median(t), 2),
                   "vs_auto": round(same_round_speedup(times["auto"], t), 3) if "auto" in times else None,
                   "per_round_s": [round(x, 3) for x in t]} for name, t in times.items()}
    document = results_document({"algo": args.algo, "env": args.env, "steps": steps, "rounds": args.rounds,
                                 "threads": torch.get_num_threads()}, learners=rows)
    if args.json:
        print(json.dumps(document, indent=2))
    else:
        for name, row in rows.items():
            print(f"{name:16s} {row['env_steps_per_s']:8.2f} env steps/s   x{row['vs_auto']} vs auto (same rounds)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
