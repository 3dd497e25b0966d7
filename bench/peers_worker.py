"""One learner of bench/peers.py, kept alive across rounds: warm up once, then time what the driver
asks.

    python bench/peers_worker.py --framework redq-cli --learner sac  # this project's interpreter
    bench/.peers-venv/bin/python bench/peers_worker.py --framework sbx --learner droq

The driver (bench/peers.py) starts one worker per (framework, learner), pinned to one core with
taskset. A worker builds its learner on continuous LunarLander (batch 256, 256 x 256 networks unless
the learner's recipe says otherwise), fills the replay buffer with random transitions, trains
through a warm-up (the peers' one-off JIT compilation lands there), prints one JSON line
{"ready": ..., "steps_per_s": ...} and then answers each line "run STEPS" on stdin with
{"steps": STEPS, "seconds": S}: STEPS env steps of the training phase (act, env step, store, the
learner's gradient steps), timed on the wall clock.

This file imports neither redq_cli nor bench/common.py at the top: the peers run in their own
virtual environment (bench/.peers-venv), which holds stable-baselines3 and sbx-rl but not this
project.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ENV_ID, ENV_KWARGS = "LunarLander-v3", {"continuous": True}
PREFILL = 1000  # random transitions before the first gradient step, for every framework
NET = [256, 256]

# What each learner is, per framework. redq-cli: its preset (and -N/-G); SB3 and SBX: their SAC (or
# CrossQ) with the settings of the recipe. REDQ N5 G5's nearest peer is SAC with 5 critics, 5
# gradient steps per env step and one policy step per 5 (its target takes the min over all 5
# critics, REDQ's over 2 of 5).
LEARNERS = {
    "sac": {
        "redq-cli": dict(algo="sac"),
        "sb3": dict(cls="SAC", gradient_steps=1, policy_kwargs=dict(net_arch=NET)),
        "sbx": dict(cls="SAC", gradient_steps=1, policy_kwargs=dict(net_arch=NET)),
    },
    "droq": {
        "redq-cli": dict(algo="droq"),
        "sbx": dict(
            cls="SAC",
            gradient_steps=20,
            policy_delay=20,
            policy_kwargs=dict(net_arch=NET, dropout_rate=0.01, layer_norm=True),
        ),
    },
    "crossq": {
        "redq-cli": dict(algo="crossq"),
        "sbx": dict(cls="CrossQ"),
    },  # SBX's defaults: 256 x 256 policy, 1024 x 1024 critics, delay 3
    "redq-n5-g5": {
        "redq-cli": dict(algo="redq", n_critics=5, utd=5),
        "sbx": dict(
            cls="SAC",
            gradient_steps=5,
            policy_delay=5,
            policy_kwargs=dict(net_arch=NET, n_critics=5),
        ),
    },
}


def one_thread() -> None:
    """One compute thread for torch and XLA (taskset pins the process; this stops them
    oversubscribing it)."""
    os.environ.setdefault(
        "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    )
    os.environ.setdefault("OMP_NUM_THREADS", "1")


class RedqCli:
    """This project's training step, as `redq bench` times it (redq_cli.train.bench.BenchLoop)."""

    def __init__(self, settings: dict, seed: int, device: str, kernels: str = "auto") -> None:
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        import torch

        from redq_cli.algo.make_agent import make_agent
        from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config, finish
        from redq_cli.train.machine import apply_runtime_settings

        opts = BenchOptions(
            env="lunar",
            steps=200_000,
            warmup=0,
            prefill=PREFILL,
            seed=seed,
            rss_1m=False,
            threads=1,
            device=device,
            kernels=kernels,
            **settings,
        )
        cfg = bench_config(opts)
        apply_runtime_settings(cfg.threads)
        torch.manual_seed(seed)
        self.loop = BenchLoop(cfg, torch.device(device))
        self.agent = make_agent(cfg, self.loop.obs_dim, self.loop.act_dim, torch.device(device))
        self.finish = finish
        self.describe = {
            "kernels": self.agent.kernel_choice.ran,
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "update_path": self.agent.update_path,
        }

    def train(self, steps: int) -> None:
        result = None
        for _ in range(steps):
            result = self.loop.training_step(self.agent)
        self.finish(result, self.loop.device)


class StableBaselines:
    """SB3's or SBX's `learn`, continued across calls (reset_num_timesteps=False keeps env and
    buffer)."""

    def __init__(self, framework: str, settings: dict, seed: int, device: str) -> None:
        import gymnasium as gym

        if device == "cpu":
            os.environ.setdefault(
                "JAX_PLATFORMS", "cpu"
            )  # a JAX with CUDA would take the GPU otherwise
        settings = dict(settings)
        if framework == "sb3":
            import stable_baselines3 as lib
            import torch

            torch.set_num_threads(1)
            self.describe = {"stable_baselines3": lib.__version__, "torch": torch.__version__}
        else:
            import jax
            import sbx as lib

            self.describe = {"sbx": getattr(lib, "__version__", "?"), "jax": jax.__version__}
        cls = getattr(lib, settings.pop("cls"))
        env = gym.make(ENV_ID, **ENV_KWARGS)
        extra = {"device": device} if framework == "sb3" else {}
        self.model = cls(
            "MlpPolicy",
            env,
            learning_starts=PREFILL,
            batch_size=256,
            buffer_size=300_000,
            seed=seed,
            verbose=0,
            **extra,
            **settings,
        )
        self.model.learn(total_timesteps=PREFILL)  # the random warm-up: no gradient step yet

    def train(self, steps: int) -> None:
        self.model.learn(total_timesteps=steps, reset_num_timesteps=False)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n", 1)[0].split()))
    p.add_argument("--framework", required=True, choices=["redq-cli", "sb3", "sbx"])
    p.add_argument("--learner", required=True, choices=sorted(LEARNERS))
    p.add_argument(
        "--kernels", default="auto", help="redq-cli: its --kernels implementation [default: auto]"
    )
    p.add_argument(
        "--warmup-steps", type=int, default=20, help="untimed training steps after the prefill"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--device", default="cpu", help="cpu or cuda (SBX: the device JAX finds) [default: cpu]"
    )
    args = p.parse_args(argv)
    settings = LEARNERS[args.learner].get(args.framework)
    if settings is None:
        raise SystemExit(f"{args.framework} has no {args.learner}")
    one_thread()
    learner = (
        RedqCli(settings, args.seed, args.device, args.kernels)
        if args.framework == "redq-cli"
        else StableBaselines(args.framework, settings, args.seed, args.device)
    )
    start = time.perf_counter()
    learner.train(args.warmup_steps)
    first = time.perf_counter() - start
    start = (
        time.perf_counter()
    )  # a second, compile-free pass tells the driver how many steps fill a round
    learner.train(args.warmup_steps)
    rate = args.warmup_steps / (time.perf_counter() - start)
    print(
        json.dumps(
            {"ready": True, "first_warmup_s": first, "steps_per_s": rate, **learner.describe}
        ),
        flush=True,
    )
    for line in sys.stdin:
        command = line.split()
        if not command or command[0] == "quit":
            break
        steps = int(command[1])
        start = time.perf_counter()
        learner.train(steps)
        print(json.dumps({"steps": steps, "seconds": time.perf_counter() - start}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
