"""How fast a training step could get: its matrix products alone, against the whole step, ours and
the reference.

    python bench/floor.py                          # REDQ N=10 M=2 G=20 on BipedalWalker, fp32
    python bench/floor.py --algo sac
    python bench/floor.py --precision bf16 --json
    taskset -c 0 python bench/floor.py --presets --threads 1      # SAC, DroQ, REDQ N5 G5, CrossQ
    taskset -c 0 python bench/floor.py --presets --inductor 3     # and inductor's C++ GEMM template

For each learner (the plain reference of testkit/reference_redq.py and our
Agent), one training step runs under `ProductRecorder`, which notes every
matrix product it dispatches (mm, bmm, addmm, baddbmm: shapes, strides,
dtypes, so transposed and broadcast operands stay as they were). The script
then times, in the same rounds (rotating order, as in compare.py), the whole
training step and `replay` of those products alone, back to back on random
tensors of the same layouts (one tensor per distinct layout, shared by all
products of that layout).

The replay is a floor for that implementation: every product in it is
needed by the step, and replayed alone, on a few operands that stay in
cache, it runs faster than it can inside the step. So

    ceiling = reference step time / our products-alone time

bounds the speedup over the reference that our update could reach if all its
other work (elementwise ops, Adam, polyak, sampling, Python) cost nothing.
A target above the ceiling cannot be met by removing overhead; it needs fewer
or faster products (lower precision, other hardware).

`--presets` measures another floor, the one `redq bench` prints (redq_cli/train/product_floor.py,
run by floor_presets.py): the work of one env step counted from the layer shapes, at the best fp32
rate any of torch's product paths (MKL, oneDNN) gives each of its shapes on this core, against the
measured step, for the four presets of bench/peers.py on continuous LunarLander (one thread unless
--threads says otherwise; pin it with taskset). `--inductor N` adds inductor's C++ GEMM template on
the N shapes with the most work (minutes per shape to compile).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from dataclasses import dataclass

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import torch
from common import (
    add_learner_args,
    add_timing_args,
    default_steps,
    in_rotating_rounds,
    log,
    make_parser,
    results_document,
    ring_buffer_size,
    same_round_speedup,
    time_calls,
)
from torch.utils._python_dispatch import TorchDispatchMode

from redq_cli.algo.make_agent import make_agent
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, time_steps
from redq_cli.train.machine import apply_runtime_settings
from testkit.reference_redq import ReferenceREDQ

aten = torch.ops.aten
# product -> index of its first matrix operand (addmm/baddbmm take the added term first)
PRODUCTS = {aten.mm.default: 0, aten.bmm.default: 0, aten.addmm.default: 1, aten.baddbmm.default: 1}


@dataclass(frozen=True)
class TensorLayout:
    shape: tuple[int, ...]
    stride: tuple[int, ...]
    dtype: torch.dtype

    @classmethod
    def of(cls, t: torch.Tensor) -> "TensorLayout":
        return cls(tuple(t.shape), tuple(t.stride()), t.dtype)

    def fresh(self, device: torch.device) -> torch.Tensor:
        """A random tensor with exactly this layout (stride-0, i.e. broadcast, dimensions
        included)."""
        extent = 1 + sum(
            (size - 1) * step for size, step in zip(self.shape, self.stride) if size > 0
        )
        storage = torch.randn(extent, device=device).to(self.dtype)
        return storage.as_strided(self.shape, self.stride)


@dataclass(frozen=True)
class Product:
    func: object
    args: tuple  # TensorLayout for tensor arguments, the value itself otherwise
    kwargs: tuple  # sorted (name, value) pairs (addmm's and baddbmm's beta / alpha)

    @property
    def flops(self) -> float:
        """2 * (batch) * m * k * n for the matrix operands."""
        a, b = self.args[PRODUCTS[self.func]], self.args[PRODUCTS[self.func] + 1]
        batch = a.shape[0] if len(a.shape) == 3 else 1
        return 2.0 * batch * a.shape[-2] * a.shape[-1] * b.shape[-1]


class ProductRecorder(TorchDispatchMode):
    """Notes every matrix product dispatched while active, and its wall time (the ops run as
    usual)."""

    def __init__(self) -> None:
        super().__init__()
        self.products: list[Product] = []
        self.seconds: list[
            float
        ] = []  # of each product, as it ran (CPU ops finish before returning)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func not in PRODUCTS:
            return func(*args, **kwargs)
        layouts = tuple(TensorLayout.of(a) if isinstance(a, torch.Tensor) else a for a in args)
        self.products.append(Product(func, layouts, tuple(sorted(kwargs.items()))))
        start = time.perf_counter()
        out = func(*args, **kwargs)
        self.seconds.append(time.perf_counter() - start)
        return out


def record_products(fn) -> list[Product]:
    recorder = ProductRecorder()
    with recorder:
        fn()
    return recorder.products


def replayer(products: list[Product], device: torch.device):
    """A function that runs the recorded products, in order, on fresh tensors of the recorded
    layouts."""
    operands: dict[
        TensorLayout, torch.Tensor
    ] = {}  # one tensor per layout: few, small, so they stay in cache

    def operand(layout: TensorLayout) -> torch.Tensor:
        if layout not in operands:
            operands[layout] = layout.fresh(device)
        return operands[layout]

    calls = []
    for p in products:
        args = tuple(operand(a) if isinstance(a, TensorLayout) else a for a in p.args)
        calls.append((p.func, args, dict(p.kwargs)))

    def replay() -> None:
        for func, args, kwargs in calls:
            func(*args, **kwargs)

    return replay


def parse_args(argv=None):
    p = make_parser(__doc__)
    add_learner_args(p)
    add_timing_args(p, rounds=5)
    p.add_argument(
        "--by-product",
        action="store_true",
        help="instead: each of our products' time inside the step against alone [default: off]",
    )
    p.add_argument(
        "--presets",
        action="store_true",
        help="instead: the four presets against their floor, as `redq bench` counts "
        "it (one thread unless --threads) [default: off]",
    )
    p.add_argument(
        "--kernels", default="auto", help="with --presets: the implementation [default: auto]"
    )
    p.add_argument(
        "--inductor",
        type=int,
        default=0,
        metavar="N",
        help="with --presets: also time inductor's C++ GEMM template on the N shapes "
        "with the most work (minutes per shape) [default: 0]",
    )
    return p.parse_args(argv)


def say_round(r: int, rounds: int) -> None:
    log(f"round {r + 1}/{rounds}")


def ceiling_report(args, cfg, loop, learners, steps) -> dict:
    jobs, flops, counts = {}, {}, {}
    for name, learner in learners.items():
        products = record_products(lambda: loop.training_step(learner))
        flops[name], counts[name] = sum(p.flops for p in products) / cfg.utd, len(products)
        replay = replayer(products, loop.device)
        replay()
        jobs[f"{name}: step"] = lambda learner=learner: time_steps(learner, loop, steps)
        jobs[f"{name}: products"] = lambda replay=replay: time_calls(replay, steps)
    times = in_rotating_rounds(
        jobs, args.rounds, after_round=lambda r, _: say_round(r, args.rounds)
    )
    rows = []
    for name in learners:
        step_ms, products_ms = (
            1000 * statistics.median(times[f"{name}: {what}"]) / (steps * cfg.utd)
            for what in ("step", "products")
        )
        rows.append(
            {
                "learner": name,
                "step_ms_per_update": step_ms,
                "products_ms_per_update": products_ms,
                "products_share": products_ms / step_ms,
                "products_per_env_step": counts[name],
                "gflop_per_update": flops[name] / 1e9,
                "products_gflops_per_s": flops[name] / products_ms / 1e6,
            }
        )
    ours = rows[1]["learner"]
    reference_steps = times["reference: step"]
    return {
        "results": rows,
        "speedup_vs_reference": same_round_speedup(reference_steps, times[f"{ours}: step"]),
        "ceiling_vs_reference": same_round_speedup(reference_steps, times[f"{ours}: products"]),
    }


def print_ceiling(report: dict) -> None:
    print(
        f"{'learner':<12}{'step':>8}{'products alone':>16}{'share':>7}{'products':>10}"
        f"{'GFLOP':>7}{'GFLOP/s':>9}"
    )
    for row in report["results"]:
        print(
            f"{row['learner']:<12}{row['step_ms_per_update']:>8.2f}"
            f"{row['products_ms_per_update']:>16.2f}"
            f"{100 * row['products_share']:>6.0f}%{row['products_per_env_step']:>10d}"
            f"{row['gflop_per_update']:>7.2f}{row['products_gflops_per_s']:>9.0f}"
        )
    print(
        f"ours vs reference: {report['speedup_vs_reference']:.2f}x now; ceiling "
        f"{report['ceiling_vs_reference']:.2f}x (reference step / our products alone, same rounds)"
    )


def by_product_report(args, cfg, loop, agent, steps) -> dict:
    """Per distinct product of our step: its mean time inside the step (timed as it ran) and
    alone."""
    inside: dict[Product, list[float]] = {}
    alone: dict[Product, list[float]] = {}
    calls_per_round: dict[
        Product, int
    ] = {}  # the same in every round: the step's products do not change

    def one_round() -> None:
        recorder = ProductRecorder()
        with recorder:
            time_steps(agent, loop, steps)
        by_kind: dict[Product, list[float]] = {}
        for product, seconds in zip(recorder.products, recorder.seconds):
            by_kind.setdefault(product, []).append(seconds)
        for product, runs in by_kind.items():
            replay = replayer([product], loop.device)
            replay()
            inside.setdefault(product, []).append(statistics.fmean(runs))
            alone.setdefault(product, []).append(time_calls(replay, len(runs)) / len(runs))
            calls_per_round[product] = len(runs)

    for r in range(args.rounds):
        one_round()
        say_round(r, args.rounds)
    updates = steps * cfg.utd
    rows = []
    for product, n in calls_per_round.items():
        per_update = n / updates
        in_us, alone_us = (
            1e6 * per_update * statistics.median(x[product]) for x in (inside, alone)
        )
        rows.append(
            {
                "product": describe(product),
                "per_update": per_update,
                "inside_us_per_update": in_us,
                "alone_us_per_update": alone_us,
            }
        )
    rows.sort(key=lambda row: -row["inside_us_per_update"])
    return {
        "results": rows,
        "inside_ms_per_update": sum(r["inside_us_per_update"] for r in rows) / 1e3,
        "alone_ms_per_update": sum(r["alone_us_per_update"] for r in rows) / 1e3,
    }


def describe(product: Product) -> str:
    """e.g. 'bmm [10,256,256]^T @ [10,256,256]' (^T: the operand is a transposed view)."""

    def operand(layout: TensorLayout) -> str:
        transposed = len(layout.stride) >= 2 and layout.stride[-1] != 1
        return "[" + ",".join(map(str, layout.shape)) + "]" + ("^T" if transposed else "")

    first = PRODUCTS[product.func]
    name = str(product.func).split(".")[1]
    return f"{name} {operand(product.args[first])} @ {operand(product.args[first + 1])}"


def print_by_product(report: dict) -> None:
    print(f"{'product':<44}{'per update':>11}{'inside us':>11}{'alone us':>10}{'ratio':>7}")
    for row in report["results"]:
        print(
            f"{row['product']:<44}{row['per_update']:>11.2f}{row['inside_us_per_update']:>11.0f}"
            f"{row['alone_us_per_update']:>10.0f}"
            f"{row['inside_us_per_update'] / row['alone_us_per_update']:>6.2f}x"
        )
    print(
        f"all products: {report['inside_ms_per_update']:.2f} ms per update inside the step, "
        f"{report['alone_ms_per_update']:.2f} ms alone"
    )


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.presets:
        return presets_main(args)
    apply_runtime_settings(
        args.threads
    )  # as a training session does: timings without it would drop
    device = torch.device("cpu")
    cfg = bench_config(
        BenchOptions(
            env=args.env,
            algo=args.algo,
            n_critics=args.N,
            m_subset=args.M,
            utd=args.G,
            precision=args.precision,
            threads=args.threads,
            rss_1m=False,
        )
    )
    cfg.buffer_size = ring_buffer_size(cfg)
    steps = args.steps or default_steps(cfg.utd)
    loop = BenchLoop(cfg, device)
    torch.manual_seed(0)
    learners = {
        "reference": ReferenceREDQ(
            loop.obs_dim,
            loop.act_dim,
            cfg.n_critics,
            cfg.m_subset,
            cfg.critic_hidden,
            cfg.lr,
            cfg.gamma,
            cfg.tau,
            cfg.alpha,
            device=str(device),
        ),
        f"ours {args.precision}": make_agent(cfg, loop.obs_dim, loop.act_dim, device),
    }
    for learner in learners.values():
        time_steps(learner, loop, 2)  # warm-up
    if args.by_product:
        report = by_product_report(args, cfg, loop, learners[f"ours {args.precision}"], steps)
    else:
        report = ceiling_report(args, cfg, loop, learners, steps)
    settings = {
        "env_id": cfg.env_id,
        "algo": args.algo,
        "N": cfg.n_critics,
        "M": cfg.m_subset,
        "G": cfg.utd,
        "precision": args.precision,
        "threads": torch.get_num_threads(),
        "rounds": args.rounds,
        "steps_per_round": steps,
        "torch": torch.__version__,
    }
    if args.json:
        print(json.dumps(results_document(settings, **report), indent=2))
        return 0
    print(
        f"{args.algo} N={cfg.n_critics} M={cfg.m_subset} G={cfg.utd} {args.precision} "
        f"on {cfg.env_id}, "
        f"{settings['threads']} threads, {args.rounds} rounds x {steps} env steps "
        "(times per critic update)"
    )
    (print_by_product if args.by_product else print_ceiling)(report)
    return 0


def presets_main(args) -> int:
    from floor_presets import presets_report, print_presets

    report = presets_report(args)
    settings = {
        "env_id": "LunarLander-v3",
        "kernels": args.kernels,
        "rounds": args.rounds,
        "threads": args.threads or 1,
        "inductor_shapes": args.inductor,
        "torch": torch.__version__,
    }
    if args.json:
        print(json.dumps(results_document(settings, **report), indent=2))
    else:
        print_presets(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
