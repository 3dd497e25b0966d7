"""Thread counts on a quiet and a busy machine: one thread, all cores and --threads 0 side by side.

A busy machine is what users make when they train seeds side by side: `--load N` starts N
`redq train lunar --algo sac` runs on their defaults (each in its own process and folder) and times
only once they are past their warm-up. Two measurements, each in alternating rounds:

- `redq bench` env steps/s at each fixed count and at `--threads 0` (its one check of the governor);
- with `--readme`, the README's first command end to end (`redq train lunar --algo sac --steps 10000
  --start-steps 2000`, default threads), its wall-clock and its own estimate line.

    python bench/threads_under_load.py --rounds 3 --load 0 --load 2 --readme --json out.json
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common

README = ["train", "lunar", "--algo", "sac", "--steps", "10000", "--start-steps", "2000"]


def redq(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "redq_cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=3600,
    )


def start_load(count: int, folder: Path) -> list[subprocess.Popen]:
    """`count` SAC runs on their defaults, each past its 5,000-step warm-up before this returns."""
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "redq_cli",
                "train",
                "lunar",
                "--algo",
                "sac",
                "--quiet",
                "--runs-dir",
                str(folder / f"load{i}"),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        for i in range(count)
    ]
    if procs:
        time.sleep(45)  # past the random warm-up: the load trains as a run does
    return procs


def stop_load(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def bench_rate(threads: int, steps: int, cwd: Path) -> float:
    ran = redq(
        "bench",
        "lunar",
        "--algo",
        "sac",
        "--steps",
        str(steps),
        "--threads",
        str(threads),
        "--no-rss-1m",
        "--json",
        cwd=cwd,
    )
    if ran.returncode != 0:
        raise SystemExit(f"redq bench failed: {ran.stderr[-400:]}")
    return json.loads(ran.stdout)["env_steps_per_s"]


def readme_run(folder: Path) -> dict:
    start = time.perf_counter()
    ran = redq(*README, "--runs-dir", str(folder), cwd=folder)
    wall = time.perf_counter() - start
    if ran.returncode != 0:
        raise SystemExit(f"the README's command failed: {ran.stderr[-400:]}")
    estimate = next(
        (line for line in ran.stdout.splitlines() if line.startswith("expected:")), None
    )
    run = next(p for p in folder.iterdir() if p.is_dir())
    status = json.loads((run / "status.json").read_text())
    return {
        "wall_s": round(wall, 1),
        "train_time_s": status["train_time_s"],
        "estimate": estimate,
        "threads_auto": status["sessions"][-1].get("threads_auto"),
    }


def main() -> None:
    p = common.make_parser(__doc__)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=300, help="timed steps of each redq bench")
    p.add_argument(
        "--load", type=int, action="append", help="competing runs (repeatable) [default: 0 and 2]"
    )
    p.add_argument("--readme", action="store_true", help="also time the README's first command")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    cores = len(os.sched_getaffinity(0))
    counts = [1, cores, 0]
    results: dict = {"machine": common.machine_info(), "loads": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = (
            tmp / "cache"
        )  # a cold rate cache: the README run times its own rate, as a new user's does
        os.environ["REDQ_CACHE_DIR"] = str(cache)
        for load in args.load or [0, 2]:
            procs = start_load(load, tmp / f"load-{load}")
            try:
                rates: dict[int, list[float]] = {c: [] for c in counts}
                for r in range(args.rounds):
                    for c in (
                        counts[r % len(counts) :] + counts[: r % len(counts)]
                    ):  # rotating order
                        rates[c].append(bench_rate(c, args.steps, tmp))
                        print(
                            f"load {load} round {r} threads {c}: {rates[c][-1]:.1f} env steps/s",
                            flush=True,
                        )
                entry = {
                    "bench_env_steps_per_s": {str(c): v for c, v in rates.items()},
                    "median": {str(c): statistics.median(v) for c, v in rates.items()},
                }
                if args.readme:
                    folder = tmp / f"readme-{load}"
                    folder.mkdir()
                    entry["readme"] = readme_run(folder)
                    print(f"load {load} README command: {entry['readme']}", flush=True)
                results["loads"][str(load)] = entry
            finally:
                stop_load(procs)
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
