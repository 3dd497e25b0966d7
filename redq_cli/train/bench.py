"""`redq bench`: how fast the training phase runs, measured the way training runs it.

The timed loop is the trainer's inner loop after the random warm-up: act,
environment step, store, sample G minibatches at once, update. Before timing,
the buffer is pre-filled with random transitions and a few untimed steps warm
up the allocator (and torch.compile, whose one-off cost is reported apart).

Numbers reported (an "update" is one critic gradient step; the policy step is
shared out over the G critic steps of its environment step):
- env_steps_per_s, updates_per_s, ms_per_update (wall time of the loop);
- flops_per_update: an analytic count of the matrix products only
  (multiply-add = 2 FLOPs; elementwise work, Adam and polyak not counted);
- gflops_per_s: flops_per_update x updates_per_s;
- peak_rss_mb: this process's peak resident memory (getrusage);
- peak_rss_1m_buffer_mb: a separate process that allocates a 1M-transition
  buffer, writes every page of it and builds the agent (no training);
- floor: one env step's work counted from the layer shapes, timed at the best
  fp32 product rate of this core in the same run, and the measured step as a
  percentage of it (train/product_floor.py; CPU only, `--no-floor` skips it).

The options and the RunConfig they time are in train/bench_options.py
(torch-free). `BenchLoop` and `time_steps` are shared with bench/compare.py, which times the
plain reference implementation through the same loop.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import resource
import subprocess
import sys
import time
from typing import Any, Protocol

import numpy as np
import torch

from redq_cli.algo.buffer import ReplayBuffer
from redq_cli.algo.config import RunConfig
from redq_cli.algo.devices import pick_device
from redq_cli.algo.envs import make_env
from redq_cli.algo.make_agent import make_agent
from redq_cli.runs.durable import json_text
from redq_cli.train.bench_options import BenchOptions, bench_config
from redq_cli.train.machine import apply_runtime_settings
from redq_cli.train.product_floor import floor_report, format_floor
from redq_cli.train.thread_governor import faster_thread_count
from redq_cli.train.trainer import Trainer

__all__ = [
    "BenchLoop",
    "BenchOptions",
    "bench_command",
    "bench_config",
    "flops_per_update",
    "run_bench",
    "time_steps",
]


class Learner(Protocol):
    def act(self, obs) -> np.ndarray: ...
    def update(self, batches) -> Any: ...


class BenchLoop:
    """A trainer without a run folder, past its random warm-up: `training_step` is the trainer's own
    step (Trainer.training_step: act, env step, store, sample G minibatches, update) for any
    learner."""

    def __init__(self, cfg: RunConfig, device: torch.device) -> None:
        self.cfg, self.device = cfg, device
        self.trainer = Trainer(dataclasses.replace(cfg, device=str(device)))
        self.agent = self.trainer.agent  # the run's own agent, built as training builds it
        self.obs_dim = self.trainer.env.observation_space.shape[0]
        self.act_dim = self.trainer.env.action_space.shape[0]
        self.trainer.begin_episode()
        while (
            self.trainer.step < cfg.start_steps - 1
        ):  # random actions and no update: no learner is asked
            self.training_step(self.agent)

    def training_step(self, learner: Learner) -> Any:
        """One step with updates (the first is the warm-up's last random action); the update's
        result."""
        if self.trainer.training_step(learner):
            self.trainer.begin_episode()
        return self.trainer.pending_scalars


def finish(result: Any, device: torch.device) -> None:
    """Wait for queued device work: read returned scalars (one host sync) and synchronise CUDA."""
    if isinstance(result, dict):
        for value in result.values():
            if isinstance(value, torch.Tensor):
                float(value)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_steps(learner: Learner, loop: BenchLoop, steps: int) -> float:
    """Seconds for `steps` training steps (env step + G critic updates + policy update)."""
    start = time.perf_counter()
    result = None
    for _ in range(steps):
        result = loop.training_step(learner)
    finish(result, loop.device)
    return time.perf_counter() - start


def mlp_flops(sizes: list[int], batch: int) -> float:
    """Forward FLOPs of one MLP on a batch (multiply-add = 2)."""
    return 2.0 * batch * sum(a * b for a, b in zip(sizes[:-1], sizes[1:]))


def flops_per_update(cfg: RunConfig, obs_dim: int, act_dim: int) -> float:
    """Matrix-product FLOPs per critic update, with 1/G of the policy step.

    Critic step: policy forward on s' (target actions), M target critics
    forward, N critics forward and backward (backward ~ 2x forward); CrossQ
    instead runs its N critics forward and backward on the joint batch of 2B.
    Policy step: policy forward+backward, N critics forward and backward to
    the action input only (~ 2x forward in all), once per G critic steps
    (CrossQ: once per policy_delay).
    """
    critic = mlp_flops([obs_dim + act_dim, *cfg.critic_hidden, 1], cfg.batch_size)
    policy = mlp_flops([obs_dim, *cfg.policy_hidden, 2 * act_dim], cfg.batch_size)
    policy_step = 3 * policy + 2 * cfg.n_critics * critic
    if cfg.algo == "crossq":
        return policy + 3 * cfg.n_critics * 2 * critic + policy_step / cfg.policy_delay
    critic_step = policy + cfg.m_subset * critic + 3 * cfg.n_critics * critic
    return critic_step + policy_step / cfg.utd


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (Linux reports KiB, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


def rss_probe(capacity: int, cfg_json: str) -> None:
    """Child-process body: allocate and touch a buffer of `capacity`, build the agent, print peak
    RSS."""
    cfg = RunConfig.from_json(json.loads(cfg_json))
    env = make_env(cfg.env_id, cfg.env_kwargs)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    buffer = ReplayBuffer(capacity, obs_dim, act_dim)
    for array in buffer.data.values():
        array.fill(1.0)  # np.zeros pages are lazy; a full buffer has written all of them
    apply_runtime_settings(cfg.threads)  # as a training process would
    make_agent(cfg, obs_dim, act_dim, torch.device("cpu"))
    print(
        json.dumps(
            {
                "peak_rss_mb": peak_rss_mb(),
                "buffer_mb": sum(a.nbytes for a in buffer.data.values()) / 2**20,
            }
        )
    )


def one_million_buffer_rss(cfg: RunConfig) -> dict[str, float]:
    code = (
        "import sys; from redq_cli.train.bench import rss_probe; rss_probe(int(sys.argv[1]), "
        "sys.argv[2])"
    )
    probe_cfg = json.dumps({**cfg.to_json(), "device": "cpu", "compile": False})
    proc = subprocess.run(
        [sys.executable, "-c", code, "1000000", probe_cfg],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"1M-buffer memory probe failed: {proc.stderr.strip()[-300:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def rate_probe(cfg_json: str, threads: int, seconds: float) -> None:
    """Child-process body of the sweep's estimate (sweep/estimate.py): print training_rate's
    result."""
    rate, used = training_rate(RunConfig.from_json(json.loads(cfg_json)), threads, seconds)
    print(json.dumps({"env_steps_per_s": rate, "threads": used}))


def training_rate(full: RunConfig, threads: int, seconds: float) -> tuple[float, int]:
    """(env steps per second of a run's training phase at `threads`, the thread count it ran), timed
    for about `seconds` after two warm-up steps and one that sizes the timing (the warm-up holds
    torch.compile's first calls, far slower than a step of `--kernels compiled`). Threads 0: the
    count the run's governor would settle on now (thread_governor.py). `train` calls it in its own
    process before the run's trainer is built, which seeds every random stream afresh."""
    prefill = max(full.batch_size, 2000)
    cfg = RunConfig.from_json(
        {
            **full.to_json(),
            "start_steps": prefill,
            "buffer_size": prefill + 100_000,
            "steps": prefill + 100_000,
            "threads": threads,
        }
    )
    apply_runtime_settings(threads)
    device = pick_device(cfg.device)
    loop = BenchLoop(cfg, device)
    agent = loop.agent
    time_steps(agent, loop, 2)
    if threads == 0 and device.type == "cpu":
        faster_thread_count(
            lambda _: window_seconds_per_step(agent, loop, seconds / 4), torch.set_num_threads
        )
    per_step = time_steps(agent, loop, 1)
    steps = int(min(5000, max(3, seconds / max(per_step, 1e-6))))
    return steps / time_steps(agent, loop, steps), torch.get_num_threads()


def window_seconds_per_step(agent, loop, seconds: float = 1.0) -> float:
    """Seconds per training step over about `seconds` (one step sizes the window)."""
    per_step = time_steps(agent, loop, 1)
    steps = int(min(2000, max(3, seconds / max(per_step, 1e-6))))
    return time_steps(agent, loop, steps) / steps


def run_bench(opts: BenchOptions, say=lambda text: None) -> dict[str, Any]:
    cfg = bench_config(opts)
    apply_runtime_settings(cfg.threads)
    device = pick_device(cfg.device)
    say(f"pre-filling the buffer with {cfg.start_steps} random transitions")
    loop = BenchLoop(cfg, device)
    agent = loop.agent
    say(
        f"warm-up: {opts.warmup} training steps"
        + (" (includes torch.compile)" if cfg.compile else "")
    )
    warmup_s = time_steps(agent, loop, opts.warmup) if opts.warmup else 0.0
    if (
        cfg.threads == 0 and device.type == "cpu"
    ):  # as a run on --threads 0 would: the faster count now
        threads = faster_thread_count(
            lambda _: window_seconds_per_step(agent, loop), torch.set_num_threads
        )
        say(f"--threads 0: {threads} thread(s), the faster here now")
    say(f"timing {opts.steps} training steps ({opts.steps * cfg.utd} critic updates)")
    loop_s = time_steps(agent, loop, opts.steps)
    updates = opts.steps * cfg.utd
    flops = flops_per_update(cfg, loop.obs_dim, loop.act_dim)
    result: dict[str, Any] = {
        "env_steps_per_s": opts.steps / loop_s,
        "updates_per_s": updates / loop_s,
        "ms_per_update": 1000.0 * loop_s / updates,
        "flops_per_update": flops,
        "gflops_per_s": flops * updates / loop_s / 1e9,
        "peak_rss_mb": peak_rss_mb(),
        "warmup_s": warmup_s,
        "timed_s": loop_s,
        "settings": {
            "env_id": cfg.env_id,
            "algo": cfg.algo,
            "n_critics": cfg.n_critics,
            "m_subset": cfg.m_subset,
            "utd": cfg.utd,
            "batch_size": cfg.batch_size,
            "policy_hidden": list(cfg.policy_hidden),
            "critic_hidden": list(cfg.critic_hidden),
            "precision": cfg.precision,
            "compile": cfg.compile,
            "kernels": agent.kernel_choice.ran,
            "device": str(device),
            "threads": torch.get_num_threads(),
            "steps": opts.steps,
            "warmup": opts.warmup,
            "prefill": cfg.start_steps,
            "torch": torch.__version__,
            "machine": platform.processor() or platform.machine(),
        },
    }
    if opts.floor and device.type == "cpu":
        say("timing the step's matrix products on each path torch offers (the floor)")
        result["floor"] = floor_report(
            cfg, loop.obs_dim, loop.act_dim, loop_s / opts.steps, say=say
        )
    if opts.rss_1m:
        say("measuring the peak RSS of a 1M-transition buffer in a child process")
        probe = one_million_buffer_rss(cfg)
        result["peak_rss_1m_buffer_mb"] = probe["peak_rss_mb"]
        result["buffer_1m_mb"] = probe["buffer_mb"]
    return result


def format_bench(result: dict[str, Any]) -> str:
    s = result["settings"]
    lines = [
        f"{s['algo']} N={s['n_critics']} M={s['m_subset']} G={s['utd']} critics "
        f"{'x'.join(map(str, s['critic_hidden']))} on {s['env_id']}  "
        f"({s['precision']}, compile {'on' if s['compile'] else 'off'}, {s['kernels']} kernels, "
        f"{s['device']}, {s['threads']} threads)",
        f"  env steps/s      {result['env_steps_per_s']:10.2f}",
        f"  updates/s        {result['updates_per_s']:10.1f}",
        f"  ms per update    {result['ms_per_update']:10.3f}",
        f"  GFLOP per update {result['flops_per_update'] / 1e9:10.3f}   (matrix products only)",
        f"  GFLOP/s          {result['gflops_per_s']:10.1f}",
        f"  peak RSS         {result['peak_rss_mb']:10.0f} MB",
        (
            f"  warm-up          {result['warmup_s']:10.2f} s   ({s['warmup']} steps; "
            "torch.compile's cost lands here)"
        ),
    ]
    if "peak_rss_1m_buffer_mb" in result:
        lines.append(
            f"  1M buffer run    {result['peak_rss_1m_buffer_mb']:10.0f} MB peak RSS "
            f"(buffer itself {result['buffer_1m_mb']:.0f} MB)"
        )
    if "floor" in result:
        lines += format_floor(result["floor"])
    return "\n".join(lines)


def bench_command(opts: BenchOptions, json_out: bool) -> int:
    """`redq bench`: progress to stderr, the report (or one JSON object) to stdout."""

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    result = run_bench(opts, say=say)
    print(
        json_text(result, "the --json document") if json_out else format_bench(result), flush=True
    )
    return 0
