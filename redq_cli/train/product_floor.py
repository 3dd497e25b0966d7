"""`redq bench`'s floor: one env step's work at the best fp32 matrix-product rate this core gives.

The work is counted from the layer shapes (algo/step_work.py): forward, backward and optimizer,
critic steps, policy step and acting. Each distinct product of it, [m, k] @ [k, n], is timed in this
run on every path torch offers a product through (PRODUCT_PATHS, on contiguous operands, best of a
few rotating rounds); the floor is the sum over the step's products of the best path's time at
their shape, plus the elementwise work (bias, Adam, polyak) at the best rate any shape reached. No
implementation of the same update on this core can take less; the measured step as a percentage of
it says how far the step is from there.

    MKL mm, MKL bmm       torch.mm; torch.bmm over the critics at once, per critic
    oneDNN pointwise      torch.ops.mkldnn._linear_pointwise (dense in and out)
    oneDNN linear         torch._C._nn.mkldnn_linear on an input already in oneDNN's layout

inductor's C++ GEMM template is not timed here: it compiles each shape for minutes (cold compile
cache; docs/performance.md), and only for constant weights (freezing), which training's are not.
`python bench/floor.py --presets --inductor 3` times it beside these
for the three shapes with the most work.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import torch

from redq_cli.algo.kernels.matmul_path import fastest
from redq_cli.algo.step_work import PARTS, PHASES, layer_uses, products_of, step_work, total_flops

INDUCTOR_NOTE = (
    "inductor's C++ GEMM template: not timed (it compiles each shape for minutes "
    "and\n      needs constant weights; `python bench/floor.py --presets "
    "--inductor 3` times it)"
)
# A path timer: (members, m, k, n) -> a function doing one product of that shape (members at once
# for a batched path), or None where the path has no such product.
PathTimer = Callable[[int, int, int, int], Optional[Callable[[], object]]]


def _operands(members: int, m: int, k: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)  # the run's random stream is left alone
    lead = (members,) if members > 1 else ()
    return torch.randn(*lead, m, k, generator=g), torch.randn(*lead, k, n, generator=g)


def mkl_mm(members, m, k, n):
    a, b = _operands(1, m, k, n)
    return lambda: torch.mm(a, b)


def mkl_bmm(members, m, k, n):
    if members == 1:
        return None
    a, b = _operands(members, m, k, n)
    return lambda: torch.bmm(a, b)


def onednn_pointwise(members, m, k, n):
    a, b = _operands(1, m, k, n)
    weight = b.t().contiguous()  # a linear's weight is [n, k]
    return lambda: torch.ops.mkldnn._linear_pointwise(a, weight, None, "none", [], "")


def onednn_linear(members, m, k, n):
    a, b = _operands(1, m, k, n)
    a_onednn, weight = a.to_mkldnn(), b.t().contiguous()
    return lambda: torch._C._nn.mkldnn_linear(a_onednn, weight, None)


PRODUCT_PATHS: dict[str, PathTimer] = {
    "MKL mm": mkl_mm,
    "MKL bmm": mkl_bmm,
    "oneDNN pointwise": onednn_pointwise,
    "oneDNN linear": onednn_linear,
}
BATCHED_PATHS = {"MKL bmm"}  # their timer does all the members at once


def shape_rates(
    shapes: list[tuple[int, int, int, int]], paths: dict[str, PathTimer], say=lambda text: None
) -> dict[tuple, dict[str, float]]:
    """Seconds per single product [m, k] @ [k, n] on each path, per (members, m, k, n)."""
    seconds = {}
    with torch.no_grad(), torch.autocast("cpu", enabled=False):
        for i, shape in enumerate(shapes):
            calls = {name: fn for name, timer in paths.items() if (fn := timer(*shape)) is not None}
            per_call = fastest(calls, rounds=3)
            members = shape[0]
            seconds[shape] = {
                name: t / members if name in BATCHED_PATHS else t for name, t in per_call.items()
            }
            if (i + 1) % 10 == 0:
                say(f"floor: timed {i + 1} of {len(shapes)} product shapes")
    return seconds


def floor_report(
    cfg: Any,
    obs_dim: int,
    act_dim: int,
    measured_s: float,
    extra_paths: Optional[dict[str, PathTimer]] = None,
    not_timed: Optional[str] = INDUCTOR_NOTE,
    say=lambda text: None,
) -> dict:
    """The floor of one env step against `measured_s`, the measured seconds per env step;
    `extra_paths` are timed beside PRODUCT_PATHS, `not_timed` says what was left out."""
    work = step_work(cfg, obs_dim, act_dim)
    products = products_of(layer_uses(cfg, obs_dim, act_dim))
    shapes = sorted({(p.members, p.m, p.k, p.n) for p in products})
    paths = {**PRODUCT_PATHS, **(extra_paths or {})}
    seconds = shape_rates(shapes, paths, say)
    best = {shape: min(by_path.values()) for shape, by_path in seconds.items()}
    peak = max(2.0 * m * k * n / best[(members, m, k, n)] for members, m, k, n in shapes)
    product_flops = sum(p.flops for p in products)
    other_flops = total_flops(work) - product_flops
    floor_s = sum(p.per_env_step * p.members * best[(p.members, p.m, p.k, p.n)] for p in products)
    floor_s += other_flops / peak
    rows = []
    for shape in shapes:
        members, m, k, n = shape
        flops = sum(p.flops for p in products if (p.members, p.m, p.k, p.n) == shape)
        rates = {name: 2.0 * m * k * n / t / 1e9 for name, t in seconds[shape].items()}
        rows.append(
            {
                "shape": f"{members}x[{m},{k}]@[{k},{n}]",
                "gflop_per_env_step": flops / 1e9,
                "best_path": max(rates, key=rates.get),
                "gflops_per_s": rates,
            }
        )
    rows.sort(key=lambda row: -row["gflop_per_env_step"])
    return {
        "gflop_per_env_step": {
            part: {phase: work[part][phase] / 1e9 for phase in PHASES} for part in PARTS
        },
        "gflop_total": total_flops(work) / 1e9,
        "product_share": product_flops / total_flops(work),
        "peak_gflops_per_s": peak / 1e9,
        "floor_ms": 1e3 * floor_s,
        "measured_ms": 1e3 * measured_s,
        "measured_percent_of_floor": 100.0 * measured_s / floor_s,
        "paths": list(paths),
        "shapes": rows,
        "not_timed": not_timed,
        "threads": torch.get_num_threads(),
    }


def format_floor(floor: dict, top: int = 4) -> list[str]:
    """The floor section of `redq bench`'s report."""
    lines = [
        f"  floor (fp32, {floor['threads']} threads; paths {', '.join(floor['paths'])})",
        "    GFLOP per env step" + "".join(f"{name:>10}" for name in (*PHASES, "total")),
    ]
    for part, phases in floor["gflop_per_env_step"].items():
        cells = "".join(f"{phases[phase]:>10.4f}" for phase in PHASES)
        lines.append(f"    {part:<19}{cells}{sum(phases.values()):>10.4f}")
    lines.append(
        f"    {'all':<49}{floor['gflop_total']:>10.4f}"
        f"   ({100 * floor['product_share']:.0f}% in matrix products)"
    )
    lines.append(f"    the {top} shapes with the most work, GFLOP/s on each path:")
    for row in floor["shapes"][:top]:
        rates = ", ".join(f"{name} {rate:.0f}" for name, rate in row["gflops_per_s"].items())
        lines.append(f"    {row['shape']:<24}{row['gflop_per_env_step']:8.4f} GFLOP  {rates}")
    lines += [
        f"    floor            {floor['floor_ms']:10.3f} ms per env step (each shape on its "
        f"best path, the rest at the best rate, {floor['peak_gflops_per_s']:.0f} GFLOP/s)",
        f"    measured         {floor['measured_ms']:10.3f} ms per env step = "
        f"{floor['measured_percent_of_floor']:.0f}% of the floor",
    ]
    if floor["not_timed"]:
        lines.append(f"    {floor['not_timed']}")
    return lines
