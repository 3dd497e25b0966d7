"""Every matrix product on the path a short measurement finds fastest on this CPU: oneDNN or MKL.

`FastestProducts` is a network's `products` (algo/nets.py's hook): for each product shape the run
meets it times both paths once and keeps the faster, ties to MKL; the choices are cached per CPU
kind and torch version (docs/performance.md, `fastest-matmul`).

    mkl     F.linear and torch.baddbmm, as the reference (bit for bit the autograd implementation)
    onednn  torch's mkldnn_linear on an input in oneDNN's layout (x.to_mkldnn(), .to_dense() after);
            the ensemble's batched product as one of those per critic, stacked
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import torch
import torch.nn.functional as F

from redq_cli.algo.step_work import LayerShape
from redq_cli.cpu_kind import cpu_kind
from redq_cli.user_cache import user_cache_dir

PATHS = ("mkl", "onednn")
MATMUL_PATHS_FILE = "matmul-paths.json"
# oneDNN must win by this fraction: a near-tie measured on a busy core may flip either way, and
# MKL is the reference path (bit-identical to the autograd implementation).
TIE_MARGIN = 0.05
ROUNDS, MIN_ROUND_S = 5, 0.002


def linear_onednn(
    x: torch.Tensor, weight: torch.Tensor, bias: Optional[torch.Tensor]
) -> torch.Tensor:
    """F.linear(x, weight, bias) on oneDNN, differentiable by torch's own derivatives."""
    return torch._C._nn.mkldnn_linear(x.contiguous().to_mkldnn(), weight, bias).to_dense()


def batched_onednn(bias: torch.Tensor, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """torch.baddbmm(bias, x, w) on oneDNN: one linear per critic, [K, B, in] @ [K, in, out].

    unbind's backward stacks the critics' gradients (one pass), where indexing each critic would
    add a full-size zero tensor per critic."""
    members = zip(x.unbind(0), w.unbind(0), bias.unbind(0))
    return torch.stack([linear_onednn(xk, wk.t(), bk.reshape(-1)) for xk, wk, bk in members])


LINEAR: dict[str, Callable] = {"mkl": F.linear, "onednn": linear_onednn}
BATCHED: dict[str, Callable] = {"mkl": torch.baddbmm, "onednn": batched_onednn}


@dataclass(frozen=True)
class Shape(LayerShape):
    """One product as the path choice sees it: a layer's shape (algo/step_work.py's fields)."""

    def key(self, threads: int) -> str:
        """e.g. 'batched 5x256: 256->256, grads of weight+input, 1 thread(s)'."""
        grads = "+".join(
            name
            for name, wanted in (("weight", self.weight_grad), ("input", self.input_grad))
            if wanted
        )
        return (
            f"{self.kind} {self.members}x{self.rows}: {self.fan_in}->{self.fan_out}, "
            f"grads of {grads or 'none'}, {threads} thread(s)"
        )


def fastest(
    candidates: dict[str, Callable[[], object]],
    rounds: int = ROUNDS,
    min_round_s: float = MIN_ROUND_S,
) -> dict[str, float]:
    """Seconds per call of each candidate: the best of `rounds` rounds in a rotating order (a busy
    core only adds time), each round long enough to read a clock over."""
    repeats = {}
    for name, fn in candidates.items():
        fn()  # first call: allocations, oneDNN's primitive cache
        start = time.perf_counter()
        fn()
        repeats[name] = max(1, math.ceil(min_round_s / max(time.perf_counter() - start, 1e-7)))
    best = dict.fromkeys(candidates, math.inf)
    names = list(candidates)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            start = time.perf_counter()
            for _ in range(repeats[name]):
                candidates[name]()
            best[name] = min(best[name], (time.perf_counter() - start) / repeats[name])
    return best


def measure_paths(shape: Shape) -> dict[str, float]:
    """Seconds per call of the shape's product on each path, forward and the backward it needs."""
    g = torch.Generator().manual_seed(0)
    lead = (shape.members,) if shape.kind == "batched" else ()
    x = torch.randn(*lead, shape.rows, shape.fan_in, generator=g).requires_grad_(shape.input_grad)
    if shape.kind == "batched":
        w = torch.randn(shape.members, shape.fan_in, shape.fan_out, generator=g)
        b = torch.randn(shape.members, 1, shape.fan_out, generator=g)
    else:
        w = torch.randn(shape.fan_out, shape.fan_in, generator=g)
        b = torch.randn(shape.fan_out, generator=g)
    w.requires_grad_(shape.weight_grad)
    b.requires_grad_(shape.weight_grad)
    wanted = [t for t in (x, w, b) if t.requires_grad]

    def run(path: str) -> Callable[[], object]:
        def call():
            y = BATCHED[path](b, x, w) if shape.kind == "batched" else LINEAR[path](x, w, b)
            return torch.autograd.grad(y, wanted, torch.ones_like(y)) if wanted else y

        return call

    with torch.autocast("cpu", enabled=False), torch.set_grad_enabled(bool(wanted)):
        return fastest({path: run(path) for path in PATHS})


def choose(seconds: dict[str, float]) -> str:
    return "onednn" if seconds["onednn"] < (1.0 - TIE_MARGIN) * seconds["mkl"] else "mkl"


class FastestProducts:
    """A network's `products` (nets.py): each product shape on the path measured fastest."""

    def __init__(
        self,
        cache_file: Optional[Path],
        cpu: str,
        measure: Optional[Callable[[Shape], dict[str, float]]] = None,
    ) -> None:
        self.cache_file, self.cpu = cache_file, cpu
        self.measure = measure or measure_paths
        self.choices: dict[str, dict] = read_choices(cache_file, cpu) if cache_file else {}
        # (Shape's fields..., threads) -> path, for the shapes this process met: a tuple looked up
        # on every product, where building the cache's string key would cost a few microseconds.
        self.met: dict[tuple, str] = {}

    def linear(
        self, x: torch.Tensor, weight: torch.Tensor, bias: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        if not _measurable(x, weight):
            return F.linear(x, weight, bias)
        key = (
            "linear",
            1,
            x.numel() // x.shape[-1],
            weight.shape[1],
            weight.shape[0],
            *_grads(x, weight),
            torch.get_num_threads(),
        )
        return LINEAR[self.met.get(key) or self.path(key)](x, weight, bias)

    def batched(self, bias: torch.Tensor, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        if not _measurable(x, w) or x.dim() != 3 or bias.dim() != 3 or bias.shape[1] != 1:
            return torch.baddbmm(bias, x, w)  # the per-critic linear takes one bias row per critic
        key = (
            "batched",
            x.shape[0],
            x.shape[1],
            w.shape[1],
            w.shape[2],
            *_grads(x, w),
            torch.get_num_threads(),
        )
        return BATCHED[self.met.get(key) or self.path(key)](bias, x, w)

    def path(self, key: tuple) -> str:
        """A shape's path (key: its fields and the thread count): as chosen before (the cache),
        else measured and kept."""
        shape, threads = Shape(*key[:-1]), key[-1]
        entry = self.choices.get(shape.key(threads))
        if entry is None:
            seconds = self.measure(shape)
            entry = self.choices[shape.key(threads)] = {"path": choose(seconds), "seconds": seconds}
            if self.cache_file is not None:
                write_choices(self.cache_file, self.cpu, self.choices)
        self.met[key] = entry["path"]
        return entry["path"]

    def counts(self) -> dict[str, int]:
        """How many of the shapes this process met run on each path."""
        chosen = list(self.met.values())
        return {path: chosen.count(path) for path in PATHS}


def _measurable(x: torch.Tensor, w: torch.Tensor) -> bool:
    """fp32 on a CPU, outside autocast: where the two paths compute the same thing."""
    return (
        x.device.type == "cpu"
        and x.dtype == w.dtype == torch.float32
        and not torch.is_autocast_enabled("cpu")
    )


def _grads(x: torch.Tensor, w: torch.Tensor) -> tuple[bool, bool]:
    """(weight gradient, input gradient) the backward of a product of x and w will compute."""
    on = torch.is_grad_enabled()
    return on and w.requires_grad, on and x.requires_grad


def read_choices(file: Path, cpu: str) -> dict[str, dict]:
    """The cached choices when made on this CPU kind and torch version; else none (measured anew).
    A damaged file or entry is no cache: the choice is only ever a speed, never a result."""
    try:
        if file.is_symlink() or not file.is_file():
            return {}
        data = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    mine = (cpu, torch.__version__)
    if not isinstance(data, dict) or (data.get("cpu"), data.get("torch")) != mine:
        return {}
    choices = data.get("choices")
    if not isinstance(choices, dict):
        return {}
    return {
        key: entry
        for key, entry in choices.items()
        if isinstance(entry, dict) and entry.get("path") in PATHS
    }


def write_choices(file: Path, cpu: str, choices: dict[str, dict]) -> None:
    """Replace the cache file in one step (a reader sees the old or the new one); a cache folder
    that cannot be written leaves the choices in this process only."""
    text = json.dumps({"cpu": cpu, "torch": torch.__version__, "choices": choices}, indent=1)
    tmp = file.with_name(f".{file.name}.{os.getpid()}.tmp")
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, file)
    except OSError:
        tmp.unlink(missing_ok=True)


def use_products(products, *networks) -> None:
    """Give every module of `networks` (None skipped) that has a `products` hook this one."""
    for network in networks:
        for module in network.modules() if network is not None else ():
            if hasattr(type(module), "products"):
                module.products = products


def default_products() -> FastestProducts:
    """The products of a run: choices cached per CPU kind in the user's cache folder."""
    return FastestProducts(user_cache_dir() / MATMUL_PATHS_FILE, cpu_kind()["label"])
