"""floor.py --presets: the four presets of bench/peers.py against their floor, in one table.

Not a script: floor.py's `--presets` runs it. Each preset (peers_worker.LEARNERS' redq-cli settings,
continuous LunarLander, batch 256) is timed as `redq bench` times it (BenchLoop, `time_steps`) for
--rounds rounds, the median env step taken; then redq_cli/train/product_floor.py times the step's
product shapes on every path in the same process and gives the floor. `--inductor N` adds inductor's
C++ GEMM template for the N shapes with the most work: each compiles for minutes (cold compile
cache), and only with frozen (constant) weights.
"""

from __future__ import annotations

import statistics
import time

import torch
from common import default_steps, log, ring_buffer_size
from peers_worker import LEARNERS, PREFILL

from redq_cli.algo.step_work import layer_uses, products_of
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, time_steps
from redq_cli.train.machine import apply_runtime_settings
from redq_cli.train.product_floor import INDUCTOR_NOTE, floor_report

# The table's names for bench/peers.py's learners (peers_worker.LEARNERS' keys).
PRESETS = {"SAC": "sac", "DroQ": "droq", "REDQ N5 G5": "redq-n5-g5", "CrossQ": "crossq"}


def inductor_timer(allowed: set[tuple[int, int, int, int]]):
    """A product_floor path timer: inductor's C++ GEMM template, compiling `allowed` shapes only."""

    def timer(members: int, m: int, k: int, n: int):
        if (members, m, k, n) not in allowed:
            return None
        import torch._inductor.config as inductor_config  # loads the compiler stack: only here

        inductor_config.freezing = True  # the template takes constant weights only
        layer = torch.nn.Linear(k, n, bias=False).eval()
        program = torch.compile(
            layer,
            dynamic=False,
            options={"max_autotune": True, "max_autotune_gemm_backends": "CPP"},
        )
        x = torch.randn(m, k, generator=torch.Generator().manual_seed(0))
        start = time.perf_counter()
        try:
            with torch.no_grad():
                program(x)
        except Exception as exc:  # the template declines some shapes: say so, time the others
            log(f"inductor: [{m},{k}]@[{k},{n}] not compiled ({type(exc).__name__})")
            return None
        log(f"inductor: [{m},{k}]@[{k},{n}] compiled in {time.perf_counter() - start:.0f} s")
        return lambda: program(x)

    return timer


def preset_row(name: str, args) -> dict:
    settings = LEARNERS[PRESETS[name]]["redq-cli"]
    opts = BenchOptions(
        env="lunar",
        prefill=PREFILL,
        rss_1m=False,
        floor=False,
        threads=args.threads or 1,
        kernels=args.kernels,
        **settings,
    )
    cfg = bench_config(opts)
    cfg.buffer_size = ring_buffer_size(cfg)
    apply_runtime_settings(cfg.threads)
    loop = BenchLoop(cfg, torch.device("cpu"))
    steps = args.steps or default_steps(cfg.utd)
    time_steps(loop.agent, loop, 3)  # warm-up (fastest-matmul measures its shapes here)
    seconds = [time_steps(loop.agent, loop, steps) / steps for _ in range(args.rounds)]
    extra, not_timed = {}, INDUCTOR_NOTE
    if args.inductor:
        products = products_of(layer_uses(cfg, loop.obs_dim, loop.act_dim))
        work: dict[tuple, float] = {}
        for p in products:
            work[(p.members, p.m, p.k, p.n)] = work.get((p.members, p.m, p.k, p.n), 0.0) + p.flops
        top = set(sorted(work, key=work.get, reverse=True)[: args.inductor])
        extra = {"inductor C++ GEMM": inductor_timer(top)}
        not_timed = (
            f"inductor's C++ GEMM template timed on the {args.inductor} shapes with "
            "the most work only"
        )
    floor = floor_report(
        cfg, loop.obs_dim, loop.act_dim, statistics.median(seconds), extra, not_timed, say=log
    )
    log(f"{name}: {floor['measured_ms']:.1f} ms per env step, floor {floor['floor_ms']:.2f} ms")
    return {
        "preset": name,
        "kernels": loop.agent.kernel_choice.ran,
        "steps_per_round": steps,
        "round_ms": [1e3 * s for s in seconds],
        **floor,
    }


def presets_report(args) -> dict:
    return {"results": [preset_row(name, args) for name in PRESETS]}


def print_presets(report: dict) -> None:
    print(
        f"{'preset':<12}{'kernels':<16}{'GFLOP/step':>11}{'fwd':>8}{'bwd':>8}{'opt':>8}"
        f"{'floor ms':>10}{'ours ms':>10}{'ours/floor':>11}  largest shape: best path"
    )
    for row in report["results"]:
        phases = {
            phase: sum(parts[phase] for parts in row["gflop_per_env_step"].values())
            for phase in ("forward", "backward", "optimizer")
        }
        top = row["shapes"][0]
        print(
            f"{row['preset']:<12}{row['kernels']:<16}{row['gflop_total']:>11.3f}"
            f"{phases['forward']:>8.3f}{phases['backward']:>8.3f}{phases['optimizer']:>8.4f}"
            f"{row['floor_ms']:>10.2f}{row['measured_ms']:>10.2f}"
            f"{row['measured_percent_of_floor']:>10.0f}%  {top['shape']}: {top['best_path']}"
        )
    print(
        "floor: the step's work at the best fp32 product rate per shape, timed in the same run "
        "(paths: " + ", ".join(report["results"][0]["paths"]) + ")"
    )
