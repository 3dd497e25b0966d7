"""Where a training step's time goes, by class of operation, against its matrix products (the
floor).

    python bench/op_classes.py --algo sac --steps 50 --threads 1
    python bench/op_classes.py --algo droq --steps 4 --threads 1

One learner (`--kernels`, by default `auto`) runs --steps training steps of LunarLander through
redq_cli.train.bench.BenchLoop under torch.profiler (CPU, no stacks). Every aten operation's self
time is put in one class:

- products: mm, bmm, addmm, baddbmm (the floor: a step cannot be cheaper than its products);
- optimizer: Adam's kernels and the polyak lerp (_fused_adam, _foreach_*);
- random: randperm, normal, bernoulli, uniform (the draws);
- elementwise and other aten: everything else that runs a kernel (activations, their backward,
  losses, reductions, copies, cat, index_select, layer_norm, dropout's mask arithmetic);
- outside aten: the step's wall time minus all aten self time: Python, the autograd engine's
  bookkeeping, dispatch, the env step and the buffer's sampling.

The profiler adds its own cost to every op, so the outside-aten share is an upper bound; products
and kernels are timed as they ran. Printed: ms per env step per class and its share of the step, and
the step's time as a multiple of its products' time.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import torch
from common import add_learner_args, add_timing_args, log, make_parser, results_document
from torch.profiler import ProfilerActivity, profile

from redq_cli.algo.kernels import KERNELS
from redq_cli.algo.make_agent import make_agent
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, time_steps
from redq_cli.train.machine import apply_runtime_settings

PRODUCTS = {"aten::mm", "aten::bmm", "aten::addmm", "aten::baddbmm"}
RANDOM = {
    "aten::randperm",
    "aten::normal_",
    "aten::bernoulli_",
    "aten::uniform_",
    "aten::randn",
    "aten::randint",
}


def op_class(name: str) -> str:
    if name in PRODUCTS:
        return "products"
    if "adam" in name or name.startswith("aten::_foreach"):
        return "optimizer"
    if name in RANDOM:
        return "random"
    return "elementwise and other aten"


def main(argv=None) -> int:
    p = make_parser(__doc__)
    add_learner_args(p, env="lunar", algos=("sac", "droq", "redq", "crossq"), precision=False)
    add_timing_args(p, rounds=None)
    p.add_argument(
        "--kernels",
        default="auto",
        choices=list(KERNELS),
        help="the implementation [default: auto]",
    )
    args = p.parse_args(argv)
    cfg = bench_config(
        BenchOptions(
            env=args.env,
            algo=args.algo,
            n_critics=args.N,
            m_subset=args.M,
            utd=args.G,
            threads=args.threads,
            kernels=args.kernels,
            rss_1m=False,
            steps=1000,
            warmup=0,
        )
    )
    steps = args.steps or max(2, 100 // cfg.utd)
    apply_runtime_settings(cfg.threads)
    loop = BenchLoop(cfg, torch.device("cpu"))
    torch.manual_seed(0)
    agent = make_agent(cfg, loop.obs_dim, loop.act_dim, torch.device("cpu"))
    time_steps(agent, loop, 3)
    unprofiled = time_steps(agent, loop, steps)
    log(f"profiling {steps} steps")
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        start = time.perf_counter()
        time_steps(agent, loop, steps)
        wall = time.perf_counter() - start
    classes: dict[str, float] = defaultdict(float)
    for event in prof.key_averages():
        if event.key.startswith("aten::"):
            classes[op_class(event.key)] += event.self_cpu_time_total / 1e6
    classes["outside aten (upper bound)"] = wall - sum(classes.values())
    per_step = {k: 1e3 * v / steps for k, v in classes.items()}
    rows = {
        k: {"ms_per_env_step": round(v, 3), "share": round(v / (1e3 * wall / steps), 3)}
        for k, v in sorted(per_step.items(), key=lambda kv: -kv[1])
    }
    products = per_step.get("products", float("nan"))
    summary = {
        "unprofiled_ms_per_env_step": round(1e3 * unprofiled / steps, 3),
        "profiled_ms_per_env_step": round(1e3 * wall / steps, 3),
        "step_over_products": round(1e3 * unprofiled / steps / products, 2),
        "update_path": agent.update_path,
    }
    if args.json:
        print(
            json.dumps(
                results_document(
                    {
                        "algo": args.algo,
                        "steps": steps,
                        "threads": torch.get_num_threads(),
                        "kernels": args.kernels,
                    },
                    classes=rows,
                    **summary,
                ),
                indent=2,
            )
        )
        return 0
    print(
        f"{args.algo} on {cfg.env_id}, {torch.get_num_threads()} thread(s), "
        f"{agent.kernel_choice.ran}: "
        f"{summary['unprofiled_ms_per_env_step']} ms per env step unprofiled, "
        f"{summary['profiled_ms_per_env_step']} profiled"
    )
    for name, row in rows.items():
        print(f"  {name:28s} {row['ms_per_env_step']:8.2f} ms  {100 * row['share']:5.1f}%")
    print(f"  step / products (unprofiled step): {summary['step_over_products']}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
