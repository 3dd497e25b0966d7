"""Ours vs the plain reference, side by side in one process, printing speed ratios.

    python bench/compare.py                                # REDQ N=10 M=2 G=20 on BipedalWalker
    python bench/compare.py --algo sac                     # SAC (N=M=2, G=1)
    python bench/compare.py --variants fp32,bf16,bf16+compile --rounds 7 --json
    git worktree add /tmp/redq-old <rev>
    python bench/compare.py --algo sac --baseline-src /tmp/redq-old

`--baseline-src` adds, for every variant, the Agent of another checkout of
this project (learner "<variant>@base"), so a change is measured against the
code before it in the same rounds.

Every learner (the reference and each variant of ours) runs the same training
step through `redq_cli.train.bench.BenchLoop` (act, env step, store, sample G
minibatches, update). After an untimed warm-up (compile happens there), the
learners take turns in rounds, in a rotating order, each timing `--steps`
training steps. Because the development machine is shared, a disturbance hits
whole rounds; the ratio reported is the median over rounds of
(reference time / our time) within the same round, and the per-learner
numbers are medians too (best round in brackets).
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import statistics
import sys
from pathlib import Path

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
    ring_buffer_size,
    same_round_speedup,
)

from redq_cli.algo.devices import pick_device
from redq_cli.algo.make_agent import make_agent
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, flops_per_update, time_steps
from redq_cli.train.machine import apply_runtime_settings
from testkit.reference_redq import ReferenceREDQ


def parse_args(argv=None):
    p = make_parser(__doc__)
    add_learner_args(p, precision=False)
    add_timing_args(p, rounds=5)
    p.add_argument(
        "--warmup", type=int, default=3, help="untimed env steps per learner first [default: 3]"
    )
    p.add_argument(
        "--variants",
        default="fp32,bf16,fp32+compile,bf16+compile",
        help="comma list of ours: fp32, bf16, each optionally +compile [default: all four]",
    )
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto [default: cpu]")
    p.add_argument(
        "--baseline-src",
        type=Path,
        default=None,
        help=(
            "another checkout of this project whose Agent also runs, as <variant>@base "
            "[default: none]"
        ),
    )
    return p.parse_args(argv)


def build_learners(args, base, loop, device):
    baseline_agent = load_baseline_agent(args.baseline_src) if args.baseline_src else None
    learners = {}
    torch.manual_seed(0)
    learners["reference"] = ReferenceREDQ(
        loop.obs_dim,
        loop.act_dim,
        base.n_critics,
        base.m_subset,
        base.critic_hidden,
        base.lr,
        base.gamma,
        base.tau,
        base.alpha,
        device=str(device),
    )
    for name in (part.strip() for part in args.variants.split(",")):
        try:
            precision, settings = name_and_settings(
                name, ("fp32", "bf16"), {"compile": {"compile": True}}
            )
        except ValueError:
            raise SystemExit(
                f"unknown variant {name!r}: use fp32, bf16, fp32+compile or bf16+compile"
            ) from None
        cfg = bench_config(
            BenchOptions(
                env=args.env,
                algo=args.algo,
                n_critics=args.N,
                m_subset=args.M,
                utd=args.G,
                precision=precision,
                compile=settings.get("compile", False),
                device=args.device,
                threads=args.threads,
                rss_1m=False,
            )
        )
        torch.manual_seed(0)
        learners[name] = make_agent(cfg, loop.obs_dim, loop.act_dim, device)
        if baseline_agent is not None:
            torch.manual_seed(0)
            learners[f"{name}@base"] = baseline_agent(cfg, loop.obs_dim, loop.act_dim, device)
    return learners


def load_baseline_agent(src: Path):
    """The agent builder of another checkout of this project (make_agent, or its Agent class),
    beside ours.

    A checkout from before the layer folders (redq_cli/agent.py, relative
    imports) is imported under its own package name, redq_cli_base. A later one
    (redq_cli/algo/agent.py, absolute imports) is imported as redq_cli while
    this checkout's redq_cli modules are set aside; then those are put back, and
    the baseline's classes keep the modules they were built from. An import that
    the baseline makes inside a function at call time would find this
    checkout's module instead; in algo/ the one such import (before
    algo/make_agent.py) is CrossQ's, which this script does not time.
    """
    package = Path(src).resolve() / "redq_cli"
    if (package / "agent.py").is_file():
        spec = importlib.util.spec_from_file_location(
            "redq_cli_base", package / "__init__.py", submodule_search_locations=[str(package)]
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules["redq_cli_base"] = module
        spec.loader.exec_module(module)
        return importlib.import_module("redq_cli_base.agent").Agent
    if not (package / "algo" / "agent.py").is_file():
        raise SystemExit(
            f"--baseline-src {src}: neither redq_cli/agent.py nor redq_cli/algo/agent.py there"
        )

    def ours_loaded() -> dict:
        return {
            name: m
            for name, m in sys.modules.items()
            if name == "redq_cli" or name.startswith("redq_cli.")
        }

    ours = ours_loaded()
    for name in ours:
        del sys.modules[name]
    sys.path.insert(0, str(package.parent))
    try:  # the agent's builder: make_agent where it has its own module, else the Agent class
        if (package / "algo" / "make_agent.py").is_file():
            agent_class = importlib.import_module("redq_cli.algo.make_agent").make_agent
        else:
            agent_class = importlib.import_module("redq_cli.algo.agent").Agent
    finally:
        sys.path.remove(str(package.parent))
        for name in ours_loaded():
            del sys.modules[name]
        sys.modules.update(ours)
    return agent_class


def main(argv=None) -> int:
    args = parse_args(argv)
    apply_runtime_settings(
        args.threads
    )  # as a training session does: timings without it would drop
    device = pick_device(args.device)
    base = bench_config(
        BenchOptions(
            env=args.env,
            algo=args.algo,
            n_critics=args.N,
            m_subset=args.M,
            utd=args.G,
            device=args.device,
            threads=args.threads,
            rss_1m=False,
        )
    )
    steps = args.steps or default_steps(base.utd)
    base.buffer_size = ring_buffer_size(base)
    loop = BenchLoop(base, device)
    learners = build_learners(args, base, loop, device)
    warmup_s = {}
    for name, learner in learners.items():
        log(f"warm-up {name}")
        warmup_s[name] = time_steps(learner, loop, args.warmup)
    names = list(learners)
    jobs = {
        name: (lambda learner=learner: time_steps(learner, loop, steps))
        for name, learner in learners.items()
    }
    times = in_rotating_rounds(
        jobs,
        args.rounds,
        after_round=lambda r, times: log(
            f"round {r + 1}/{args.rounds}: "
            + ", ".join(
                f"{n} {1000 * times[n][-1] / (steps * base.utd):.2f} ms/update" for n in names
            )
        ),
    )
    flops = flops_per_update(base, loop.obs_dim, loop.act_dim)
    updates = steps * base.utd
    rows = []
    for name in names:
        med, best = statistics.median(times[name]), min(times[name])
        row = {
            "learner": name,
            "ms_per_update": 1000 * med / updates,
            "best_ms_per_update": 1000 * best / updates,
            "env_steps_per_s": steps / med,
            "gflops_per_s": flops * updates / med / 1e9,
            "speedup_vs_reference": same_round_speedup(times["reference"], times[name]),
            "warmup_s": warmup_s[name],
        }
        if f"{name}@base" in times:
            row["speedup_vs_base"] = same_round_speedup(times[f"{name}@base"], times[name])
        rows.append(row)
    settings = {
        "env_id": base.env_id,
        "algo": args.algo,
        "N": base.n_critics,
        "M": base.m_subset,
        "G": base.utd,
        "batch_size": base.batch_size,
        "hidden": list(base.critic_hidden),
        "steps_per_round": steps,
        "rounds": args.rounds,
        "threads": torch.get_num_threads(),
        "device": str(device),
        "torch": torch.__version__,
        "gflop_per_update": flops / 1e9,
    }
    if args.json:
        print(json.dumps(results_document(settings, results=rows), indent=2))
        return 0
    print(
        f"{args.algo} N={base.n_critics} M={base.m_subset} G={base.utd} on {base.env_id}, "
        f"{settings['threads']} threads, {args.rounds} rounds x {steps} env steps, "
        f"{flops / 1e9:.2f} GFLOP/update"
    )
    print(
        f"{'learner':<14}{'ms/update':>10}{'(best)':>8}{'env steps/s':>13}{'GFLOP/s':>9}"
        f"{'speedup':>9}{'warm-up s':>11}"
    )
    for row in rows:
        print(
            f"{row['learner']:<14}{row['ms_per_update']:>10.2f}{row['best_ms_per_update']:>8.2f}"
            f"{row['env_steps_per_s']:>13.2f}{row['gflops_per_s']:>9.1f}"
            f"{row['speedup_vs_reference']:>8.2f}x"
            f"{row['warmup_s']:>11.1f}"
        )
    for row in rows:
        if "speedup_vs_base" in row:
            print(
                f"{row['learner']} vs {row['learner']}@base (same rounds): "
                f"{row['speedup_vs_base']:.3f}x"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
