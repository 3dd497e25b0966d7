r"""The update implementations (`--kernels` names) side by side on one learner, alternating rounds.

    python bench/whole_update.py --algo sac --steps 100 --threads 1 --learners auto,compiled
    python bench/whole_update.py --algo droq --steps 5 --threads 1 --rounds 5 \
        --learners auto,sparse-dropout,compiled
    python bench/whole_update.py --algo crossq --steps 6 --threads 1 \
        --learners auto,compiled,autograd+compile

Learners, each through redq_cli.train.bench.BenchLoop (act, env step, store, sample G minibatches,
update) on LunarLander, one agent each built by make_agent: any `--kernels` value (`auto`, the
default: fused for SAC/REDQ, autograd for DroQ; `autograd`, the reference; `fused`; `compiled`, the
whole update through torch.compile, whose compile lands in the untimed warm-up; `sparse-dropout`,
DroQ only) and `compiled-eager` (the compiled implementation's two functions run eagerly:
written-out Adam, autograd.grad). A name may carry run settings after a `+`: `+compile`
(`--compile`, torch.compile of the autograd implementation's two differentiable functions) and
`+bf16` (`--precision bf16`), e.g. `autograd+compile`. Printed: env steps/s per learner (median over
rounds) and the median of per-round ratios to the first.
"""

from __future__ import annotations

import json
import os
import statistics

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import torch
from common import (
    add_learner_args,
    add_timing_args,
    default_steps,
    in_rotating_rounds,
    log,
    make_parser,
    name_and_settings,
    results_document,
    same_round_speedup,
)

from redq_cli.algo.kernels import KERNELS
from redq_cli.algo.kernels.compiled_update import whole_step_parts
from redq_cli.algo.make_agent import make_agent
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, time_steps
from redq_cli.train.machine import apply_runtime_settings

LEARNERS = (*KERNELS, "compiled-eager")
SETTINGS = {
    "compile": {"compile": True},
    "bf16": {"precision": "bf16"},
}  # what a learner's `+NAME` adds


def learner_parts(name: str) -> tuple[str, dict]:
    """`autograd+compile` -> ("autograd", {"compile": True}); ValueError for an unknown part."""
    return name_and_settings(name, LEARNERS, SETTINGS)


class Eager:
    """An agent whose `update` is the compiled implementation run eagerly, for BenchLoop (act and
    update)."""

    def __init__(self, agent) -> None:
        parts = whole_step_parts(agent, agent.algorithm, compile=False)
        self.act = agent.act
        self.update = lambda batches: agent.algorithm.update(agent, batches, parts)


def main(argv=None) -> int:
    p = make_parser(__doc__)
    add_learner_args(p, env="lunar", algos=("sac", "droq", "redq", "crossq"), precision=False)
    add_timing_args(p, rounds=5)
    p.add_argument(
        "--warmup", type=int, default=3, help="untimed env steps per learner [default: 3]"
    )
    p.add_argument(
        "--learners",
        default="auto,autograd,compiled",
        help=f"comma list of {', '.join(LEARNERS)}, each optionally with +compile or +bf16; "
        "ratios are to the first [default: auto,autograd,compiled]",
    )
    args = p.parse_args(argv)
    names = args.learners.split(",")
    unknown = []
    for name in names:
        try:
            learner_parts(name)
        except ValueError:
            unknown.append(name)
    if unknown:
        p.error(f"unknown learner(s) {', '.join(sorted(unknown))}: use {', '.join(LEARNERS)}")
    steps = args.steps or default_steps(20 if args.algo == "droq" else (args.G or 1))

    def config(kernels: str, **settings):
        return bench_config(
            BenchOptions(
                env=args.env,
                algo=args.algo,
                n_critics=args.N,
                m_subset=args.M,
                utd=args.G,
                threads=args.threads,
                kernels=kernels,
                rss_1m=False,
                steps=1000,
                warmup=0,
                **settings,
            )
        )

    cfg = config("auto")
    apply_runtime_settings(cfg.threads)
    device = torch.device("cpu")
    loop = BenchLoop(cfg, device)
    learners = {}
    for name in names:
        base, settings = learner_parts(name)
        torch.manual_seed(0)
        agent = make_agent(
            config("autograd" if base == "compiled-eager" else base, **settings),
            loop.obs_dim,
            loop.act_dim,
            device,
        )
        learners[name] = Eager(agent) if base == "compiled-eager" else agent
        log(f"warm-up {name}")
        time_steps(learners[name], loop, args.warmup)
    jobs = {
        name: (lambda learner=learner: time_steps(learner, loop, steps))
        for name, learner in learners.items()
    }
    times = in_rotating_rounds(
        jobs,
        args.rounds,
        lambda r, res: log(
            f"round {r + 1}: " + ", ".join(f"{n} {steps / v[-1]:.1f}/s" for n, v in res.items())
        ),
    )
    first = names[0]
    rows = {
        name: {
            "env_steps_per_s": round(steps / statistics.median(t), 2),
            "vs_first": round(same_round_speedup(times[first], t), 3),
            "per_round_s": [round(x, 3) for x in t],
        }
        for name, t in times.items()
    }
    document = results_document(
        {
            "algo": args.algo,
            "env": args.env,
            "steps": steps,
            "rounds": args.rounds,
            "threads": torch.get_num_threads(),
            "ratios_to": first,
            "load": os.getloadavg(),
        },
        learners=rows,
    )
    if args.json:
        print(json.dumps(document, indent=2))
    else:
        for name, row in rows.items():
            print(
                f"{name:16s} {row['env_steps_per_s']:8.2f} env steps/s   "
                f"x{row['vs_first']} vs {first} (same rounds)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
