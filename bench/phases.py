"""Where an update's time goes: the training step cut into its phases, each timed with a wall clock.

    python bench/phases.py                           # REDQ N=10 M=2 G=20, BipedalWalker, fp32
    python bench/phases.py --precision bf16
    python bench/phases.py --algo sac --steps 200
    python bench/phases.py --algo sac --count-ops    # aten operations per phase instead of times

Each timed step is the trainer's own (`Trainer.training_step` through
`redq bench`'s BenchLoop) with a learner that reads a clock as the agent acts
and as the update starts, and runs the agent's own update on its parts wrapped
from outside (`timed_parts`): the clock is read as each critic step starts
(the next actions and subset draws before it), as its loss is computed, around
the critic optimizer's step (torch's optimizer hooks) and as each step ends.
Nothing of the step or the update is copied here, and the update's code holds
no timing hooks. The compiled implementation's critic step is one program: its
parts are not told apart. On CPU every op finishes before the
next starts, so the split is exact there (on CUDA each phase would need a
synchronize, which this script does not add). Prints ms per critic update for
each phase (the policy step is shared out over its G critic updates, as in
`redq bench`).
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from functools import partial

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import torch
from common import add_learner_args, add_timing_args, default_steps, make_parser, ring_buffer_size
from torch.utils._python_dispatch import TorchDispatchMode

from redq_cli.algo.updates.parts import Parts
from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config
from redq_cli.train.machine import apply_runtime_settings

PHASES = (
    "act",
    "env step, store, sample",
    "next actions",
    "target + critic forward",
    "critic backward",
    "adam",
    "polyak",
    "policy + alpha",
)


class PhaseClock:
    """Adds the wall time since the previous `lap` to the named phase."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.last = time.perf_counter()

    def start(self) -> None:
        self.last = time.perf_counter()

    def lap(self, phase: str) -> None:
        now = time.perf_counter()
        self.seconds[phase] += now - self.last
        self.last = now


class OpCounter(TorchDispatchMode):
    """Counts the aten operations dispatched (views included), per phase, while active."""

    def __init__(self) -> None:
        super().__init__()
        self.total = 0
        self.by_phase: dict[str, int] = defaultdict(int)
        self._at_last_lap = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.total += 1
        return func(*args, **(kwargs or {}))

    def lap(self, phase: str) -> None:
        self.by_phase[phase] += self.total - self._at_last_lap
        self._at_last_lap = self.total


class CountingClock(PhaseClock):
    """A PhaseClock that also books the operations counted since the previous lap."""

    def __init__(self, counter: OpCounter) -> None:
        super().__init__()
        self.counter = counter

    def start(self) -> None:
        super().start()
        self.counter.lap("(outside)")

    def lap(self, phase: str) -> None:
        super().lap(phase)
        self.counter.lap(phase)


def timed_parts(agent, clock: PhaseClock) -> tuple[Parts, list]:
    """The agent's update parts wrapped to read `clock` at their edges, and the optimizer hooks'
    handles (remove them after). Where the critic step is the algorithm's own function, its loss is
    wrapped too, so that the forward pass and the backward pass are told apart."""
    parts, algorithm = agent.parts, agent.algorithm
    critic_step = parts.critic_step
    if getattr(critic_step, "func", critic_step) is algorithm.critic_step:
        keywords = getattr(critic_step, "keywords", {})
        critic_loss = keywords.get("critic_loss", algorithm.critic_loss)

        def timed_loss(*args):
            out = critic_loss(*args)
            clock.lap("target + critic forward")
            return out

        critic_step = partial(algorithm.critic_step, **{**keywords, "critic_loss": timed_loss})

    def timed_critic_step(*args):
        clock.lap("next actions")  # and the subset draw before this step
        out = critic_step(*args)
        clock.lap("polyak")  # what follows the optimizer's step
        return out

    def timed_policy_step(*args):
        out = parts.policy_step(*args)
        clock.lap("policy + alpha")
        return out

    hooks = [
        agent.critic_optimizer.register_step_pre_hook(lambda *_: clock.lap("critic backward")),
        agent.critic_optimizer.register_step_post_hook(lambda *_: clock.lap("adam")),
    ]
    return Parts(parts.distribution, timed_critic_step, timed_policy_step), hooks


class TimedLearner:
    """The agent as the trainer's step sees it (act, update), reading `clock` between the step's
    phases."""

    def __init__(self, agent, clock: PhaseClock) -> None:
        self.agent, self.clock = agent, clock
        self.parts, self.hooks = timed_parts(agent, clock)

    def act(self, obs):
        self.clock.start()
        action = self.agent.act(obs)
        self.clock.lap("act")
        return action

    def update(self, batches):
        self.clock.lap("env step, store, sample")
        return self.agent.algorithm.update(self.agent, batches, self.parts)

    def close(self) -> None:
        for hook in self.hooks:
            hook.remove()


def timed_training_step(agent, loop: BenchLoop, clock: PhaseClock) -> None:
    learner = TimedLearner(agent, clock)
    try:
        loop.training_step(learner)
    finally:
        learner.close()


def parse_args(argv=None):
    p = make_parser(__doc__)
    add_learner_args(p)
    add_timing_args(p, rounds=None, json_out=False)
    p.add_argument(
        "--count-ops",
        action="store_true",
        help=(
            "instead of timing, count the aten operations of one training step, per phase "
            "[default: off]"
        ),
    )
    return p.parse_args(argv)


def count_ops(agent, loop: BenchLoop) -> OpCounter:
    counter = OpCounter()
    with counter:
        timed_training_step(agent, loop, CountingClock(counter))
    return counter


def main(argv=None) -> int:
    args = parse_args(argv)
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
    apply_runtime_settings(
        args.threads
    )  # as a training session does: timings without it would drop
    steps = args.steps or default_steps(cfg.utd)
    cfg.buffer_size = ring_buffer_size(cfg)
    device = torch.device("cpu")
    loop = BenchLoop(cfg, device)
    agent = loop.agent
    warmup = PhaseClock()
    for _ in range(3):
        timed_training_step(agent, loop, warmup)
    if args.count_ops:
        counter = count_ops(agent, loop)
        print(
            f"{args.algo} N={cfg.n_critics} M={cfg.m_subset} G={cfg.utd} {cfg.precision} "
            f"on {cfg.env_id}: "
            f"{counter.total} aten operations per environment step (views included)"
        )
        for phase in PHASES:
            print(f"  {phase:<24}{counter.by_phase[phase]:8d}")
        return 0
    clock = PhaseClock()
    start = time.perf_counter()
    for _ in range(steps):
        timed_training_step(agent, loop, clock)
    total = time.perf_counter() - start
    updates = steps * cfg.utd
    print(
        f"{args.algo} N={cfg.n_critics} M={cfg.m_subset} G={cfg.utd} {cfg.precision} "
        f"on {cfg.env_id}, "
        f"{torch.get_num_threads()} threads: {1000 * total / updates:.2f} ms per critic update"
    )
    for phase in PHASES:
        ms = 1000 * clock.seconds[phase] / updates
        print(f"  {phase:<24}{ms:8.3f} ms  {100 * clock.seconds[phase] / total:5.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
