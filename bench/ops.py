"""Single-op timings behind the ensemble's speed choices, each op in isolation on a [10, 256, 256]
tensor.

    python bench/ops.py             # 2 threads
    python bench/ops.py --threads 1

Prints microseconds per call (median of --repeats timings of --calls calls) for:
the batched matrix product in fp32 and bf16 (and its GFLOP/s), ReLU as `relu_`
vs `clamp_min_` on the signed-integer view, the ReLU mask as
`threshold_backward` on floats vs on the integer views, and choosing 2 of 10
critics' weights with advanced indexing vs `index_select`. In the training
loop the same ops run slower (the update's working set does not stay in
cache); these are the isolated costs docs/performance.md quotes.
"""

from __future__ import annotations

import statistics
import sys

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import torch
from common import make_parser, time_calls

from redq_cli.algo.kernels.ensemble_mlp import relu_mask_backward
from redq_cli.algo.kernels.speed import keep_freed_memory

SHAPE = (10, 256, 256)


def microseconds(fn, calls: int, repeats: int) -> float:
    time_calls(fn, 5)  # warm-up
    return statistics.median(time_calls(fn, calls) / calls * 1e6 for _ in range(repeats))


def main(argv=None) -> int:
    p = make_parser(__doc__)
    p.add_argument("--threads", type=int, default=2, help="torch threads [default: 2]")
    p.add_argument("--calls", type=int, default=100, help="calls per timing [default: 100]")
    p.add_argument(
        "--repeats", type=int, default=5, help="timings per op, median taken [default: 5]"
    )
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    keep_freed_memory()

    def time_it(fn):
        return microseconds(fn, args.calls, args.repeats)

    flop = 2.0 * SHAPE[0] * SHAPE[1] * SHAPE[2] * SHAPE[2]
    print(f"{torch.__version__}, {torch.get_num_threads()} threads, tensors {list(SHAPE)}")
    for dtype, ints in ((torch.float32, torch.int32), (torch.bfloat16, torch.int16)):
        name = str(dtype).removeprefix("torch.")
        a, b = torch.randn(SHAPE).to(dtype), torch.randn(SHAPE).to(dtype)
        us = time_it(lambda: torch.bmm(a, b))
        print(f"{name:>9} bmm                       {us:8.0f} us  {flop / us / 1e3:6.0f} GFLOP/s")
        print(f"{name:>9} relu_                     {time_it(lambda: a.relu_()):8.0f} us")
        print(
            f"{name:>9} clamp_min_ on int view    "
            f"{time_it(lambda: a.view(ints).clamp_min_(0)):8.0f} us"
        )
        grad, out = torch.randn(SHAPE).to(dtype), torch.randn(SHAPE).to(dtype).relu_()
        us = time_it(lambda: torch.ops.aten.threshold_backward(grad, out, 0))
        print(f"{name:>9} threshold_backward        {us:8.0f} us")
        print(
            f"{name:>9} ... on the int views      "
            f"{time_it(lambda: relu_mask_backward(grad, out)):8.0f} us"
        )
    weights, members = torch.randn(SHAPE), torch.tensor([3, 7])
    print(f"  float32 weights[members]          {time_it(lambda: weights[members]):8.0f} us")
    print(
        f"  float32 index_select              "
        f"{time_it(lambda: weights.index_select(0, members)):8.0f} us"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
