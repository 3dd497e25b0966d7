"""redq-cli against the peers a user would pick instead (SB3, SBX), side by side, one core each.

    python bench/peers.py                                 # 5 rounds, all four learners, about
                                                          # 12 min
    python bench/peers.py --rounds 1 --seconds 2 --learners sac,droq          # a smoke run
    python bench/peers.py --kernels sac=fused --also-auto  # another implementation, and the
                                                           # default beside it
    python bench/peers.py --setup-only                    # only create bench/.peers-venv

redq-cli runs each learner on its fastest implementation (BEST below: a `--kernels` name, what was
measured fastest side by side on a loaded machine, docs/performance.md); --kernels changes one, and
--also-auto adds a redq-cli worker on the default (`auto`) beside it, for the gain over the default.

The peers run in their own virtual environment, bench/.peers-venv (git-ignored), which this script
creates on first use with `pip install` of stable-baselines3 and sbx-rl (and so jax, jaxlib, optax
and flax) by name; the project's own dependencies are never touched. redq-cli runs in the
interpreter that runs this script.

Every (framework, learner) pair is one long-lived worker process (bench/peers_worker.py) pinned to
one core with taskset and one compute thread. Each worker builds its learner on continuous
LunarLander (batch 256, 256 x 256 networks; SBX's CrossQ defaults of 256 policy / 1024 critics;
SBX's DroQ recipe G=20, dropout 0.01, LayerNorm), fills its buffer with 1000 random transitions and
warms up (the peers' JIT compilation lands there). Then, in each round, the workers take turns in a
rotating order, one at a time, each training for about --seconds of the training phase (a step count
fixed per worker from its warm-up rate). Reported: env steps/s per round and, per learner, the
median over rounds of redq-cli / peer taken within one round. The machine's load (uptime) is
recorded before and after each round: a busy machine slows whole rounds, which the within-round
ratio absorbs only in part.

Writes bench/results/peers-<cpu>.json (or --out).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
from common import ROOT, log, make_parser, results_document, write_json

HERE = Path(__file__).resolve().parent
PEERS_VENV = HERE / ".peers-venv"
PEER_PACKAGES = ["stable-baselines3==2.9.2", "sbx-rl==0.28.0", "gymnasium[box2d]>=1.0"]
WORKER = HERE / "peers_worker.py"
FRAMEWORKS = {
    "sac": ["redq-cli", "sb3", "sbx"],
    "droq": ["redq-cli", "sbx"],
    "crossq": ["redq-cli", "sbx"],
    "redq-n5-g5": ["redq-cli", "sbx"],
}
PEERS = ("sb3", "sbx")
# redq-cli's fastest implementation per learner (`--kernels` names), as measured side by side on a
# loaded machine (docs/performance.md): compiled on every learner, DroQ's ahead of sparse-dropout's
# 1.08x.
BEST = {"sac": "compiled", "droq": "compiled", "crossq": "compiled", "redq-n5-g5": "compiled"}


def parse_args(argv=None):
    p = make_parser(__doc__)
    p.add_argument(
        "--learners", default=",".join(FRAMEWORKS), help=f"comma list of {', '.join(FRAMEWORKS)}"
    )
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds [default: 5]")
    p.add_argument(
        "--seconds",
        type=float,
        default=10.0,
        help="timed seconds per worker per round [default: 10]",
    )
    p.add_argument(
        "--core", type=int, default=0, help="the core every worker is pinned to [default: 0]"
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda, for every learner [default: cpu]")
    p.add_argument(
        "--frameworks",
        default="redq-cli,sb3,sbx",
        help="comma list of redq-cli, sb3, sbx [default: redq-cli,sb3,sbx]",
    )
    p.add_argument(
        "--kernels",
        default="",
        help="comma list of LEARNER=NAME: redq-cli's implementation for a "
        f"learner [default: {', '.join(f'{k}={v}' for k, v in BEST.items())}]",
    )
    p.add_argument(
        "--also-auto",
        action="store_true",
        help="also run redq-cli on its default implementation "
        "(auto) where it is not the one chosen [default: off]",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="result file [default: bench/results/peers-<cpu>.json]",
    )
    p.add_argument("--setup-only", action="store_true", help="create bench/.peers-venv and stop")
    args = p.parse_args(argv)
    unknown = set(args.learners.split(",")) - set(FRAMEWORKS)
    if unknown:
        p.error(f"unknown learner(s) {', '.join(sorted(unknown))}: use {', '.join(FRAMEWORKS)}")
    args.implementations = dict(BEST)
    for item in filter(None, args.kernels.split(",")):
        learner, _, name = item.partition("=")
        if learner not in FRAMEWORKS or not name:
            p.error(
                f"--kernels takes LEARNER=NAME with a learner of {', '.join(FRAMEWORKS)}, "
                f"got {item!r}"
            )
        args.implementations[learner] = name
    return args


def peers_python() -> Path:
    """bench/.peers-venv's interpreter, creating the environment (and installing the peers) when
    missing."""
    python = PEERS_VENV / "bin" / "python"
    ready = PEERS_VENV / ".installed"
    if ready.is_file() and ready.read_text().split("\n") == PEER_PACKAGES:
        return python
    log(f"creating {PEERS_VENV} with {', '.join(PEER_PACKAGES)} (a few minutes, once)")
    subprocess.run([sys.executable, "-m", "venv", str(PEERS_VENV)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", *PEER_PACKAGES], check=True)
    ready.write_text("\n".join(PEER_PACKAGES))
    return python


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


class Worker:
    """One learner in its own process; `run(steps)` returns the seconds it took."""

    def __init__(
        self, framework: str, learner: str, python: Path, core: int, device: str, kernels: str
    ) -> None:
        self.name = (
            f"redq-cli:{kernels}/{learner}" if framework == "redq-cli" else f"{framework}/{learner}"
        )
        pin = ["taskset", "-c", str(core)] if shutil.which("taskset") else []
        self.proc = subprocess.Popen(
            [
                *pin,
                str(python),
                str(WORKER),
                "--framework",
                framework,
                "--learner",
                learner,
                "--device",
                device,
                "--kernels",
                kernels,
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        self.ready = self._reply()

    def _reply(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(
                f"worker {self.name} exited (code {self.proc.wait()}); see its stderr above"
            )
        return json.loads(line)

    def run(self, steps: int) -> float:
        self.proc.stdin.write(f"run {steps}\n")
        self.proc.stdin.flush()
        return self._reply()["seconds"]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.flush()
            try:
                self.proc.wait(timeout=120)
            except subprocess.TimeoutExpired:  # a slow exit must not lose the rounds measured
                self.proc.kill()


def median(values):
    values = sorted(values)
    mid = len(values) // 2
    return values[mid] if len(values) % 2 else (values[mid - 1] + values[mid]) / 2


def summarise(rates: dict[str, list[float]], learners: list[str]) -> dict:
    """Per learner and each redq-cli worker: ours / peer per round and their median."""
    summary = {}
    for learner in learners:
        ours = [
            name for name in rates if name.startswith("redq-cli:") and name.endswith(f"/{learner}")
        ]
        for us in ours:
            for peer in PEERS:
                ratios = [a / b for a, b in zip(rates[us], rates.get(f"{peer}/{learner}", []))]
                if ratios:
                    summary[f"{us.split('/')[0]} vs {peer} ({learner})"] = {
                        "per_round": [round(r, 3) for r in ratios],
                        "median": round(median(ratios), 3),
                    }
    return summary


def worker_plan(args) -> list[tuple[str, str, str]]:
    """(framework, learner, kernels) for every worker, in the order they start and first run."""
    plan = []
    for learner in args.learners.split(","):
        for fw in FRAMEWORKS[learner]:
            if fw not in args.frameworks.split(","):
                continue
            if fw != "redq-cli":
                plan.append((fw, learner, "auto"))
                continue
            plan.append((fw, learner, args.implementations[learner]))
            if args.also_auto and args.implementations[learner] != "auto":
                plan.append((fw, learner, "auto"))
    return plan


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def main(argv=None) -> int:
    args = parse_args(argv)
    plan = worker_plan(args)
    python_peers = (
        peers_python() if any(fw in PEERS for fw, _, _ in plan) or args.setup_only else None
    )
    if args.setup_only:
        print(python_peers)
        return 0
    from redq_cli.train.machine import cpu_model

    learners = args.learners.split(",")
    started = time.monotonic()
    workers: dict[str, Worker] = {}
    try:
        for fw, learner, kernels in plan:  # one at a time: warm-ups (and compiles) do not overlap
            log(
                f"starting {fw}/{learner}"
                + (f" on --kernels {kernels}" if fw == "redq-cli" else "")
            )
            worker = Worker(
                fw,
                learner,
                Path(sys.executable) if fw == "redq-cli" else python_peers,
                args.core,
                args.device,
                kernels,
            )
            workers[worker.name] = worker
        warmed_up_s = time.monotonic() - started
        steps = {
            name: max(1, round(w.ready["steps_per_s"] * args.seconds))
            for name, w in workers.items()
        }
        rates: dict[str, list[float]] = {name: [] for name in workers}
        loads = []
        names = list(workers)
        for r in range(args.rounds):
            before = {"uptime": uptime(), "loadavg": load_average()}
            for name in names[r % len(names) :] + names[: r % len(names)]:
                rates[name].append(steps[name] / workers[name].run(steps[name]))
            loads.append(
                {"before": before, "after": {"uptime": uptime(), "loadavg": load_average()}}
            )
            log(
                f"round {r + 1}/{args.rounds}: "
                + ", ".join(f"{n} {v[-1]:.1f}" for n, v in rates.items())
            )
    finally:
        for worker in workers.values():
            worker.close()
    summary = summarise(rates, learners)
    cpu = cpu_model()
    settings = {
        "env": "LunarLander-v3 continuous",
        "batch_size": 256,
        "rounds": args.rounds,
        "seconds_per_round": args.seconds,
        "core": args.core,
        "threads_per_learner": 1,
        "device": args.device,
        "cpu": cpu,
        "redq_cli_ran": {
            n: w.ready["kernels"] for n, w in workers.items() if n.startswith("redq-cli:")
        },
        "warm_up_s": round(warmed_up_s, 1),
        "total_s": round(time.monotonic() - started, 1),
        "steps_per_round": steps,
        "command": "python bench/peers.py " + " ".join(argv or sys.argv[1:]),
    }
    document = results_document(
        settings,
        peers={n: w.ready for n, w in workers.items()},
        env_steps_per_s={n: [round(v, 2) for v in vals] for n, vals in rates.items()},
        ratios=summary,
        load=loads,
    )
    slug = re.sub(r"[^a-z0-9]+", "-", cpu.lower()).strip("-") or "cpu"
    path = write_json(args.out or HERE / "results" / f"peers-{slug}.json", document)
    print(
        f"{cpu}; load average before the first round "
        f"{loads[0]['before']['loadavg'] if loads else '?'}"
    )
    for key, value in summary.items():
        print(f"{key:44s} median {value['median']:.2f}  per round {value['per_round']}")
    log(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
