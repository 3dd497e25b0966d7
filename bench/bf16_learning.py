"""Does bf16 learn like fp32? Trains seeds x {fp32, bf16} with `redq train` and compares final returns.

The full check from issue 5 (hours on the 2-core development machine; days
for REDQ N=10 G=20):

    python bench/bf16_learning.py --env lunar -N 5 -G 5 --seeds 0,1,2 --steps 100000 --last 100

A reduced check that fits in about half an hour on 2 shared cores (the one
reported in docs/performance.md's bf16 section):

    python bench/bf16_learning.py --env Pendulum-v1 -N 5 -G 5 --seeds 0,1,2 --steps 6000 \
        --start-steps 1000 --last 10 --workers 6 --out runs/bf16-check-pendulum

Each (precision, seed) run is an ordinary run folder under --out (named
<precision>-s<seed>) that checkpoints every --save-every steps; finished runs
are reused and interrupted ones resumed (`redq resume`) from their last
checkpoint, so the script can be stopped and re-run with the same command.
The verdict follows the issue: bf16 and fp32 "match" when each one's mean
final return (mean of the last --last training episodes, per seed,
then over seeds) lies within the other's seed range (min..max over seeds).
It prints a table and writes summary.json and curves.png (fp32 and bf16 curves).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="lunar")
    p.add_argument("--algo", default="redq")
    p.add_argument("-N", type=int, default=5)
    p.add_argument("-M", type=int, default=2)
    p.add_argument("-G", type=int, default=5)
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--start-steps", type=int, default=5000)
    p.add_argument("--last", type=int, default=100, help="episodes in the final-return mean")
    p.add_argument("--workers", type=int, default=2, help="runs at once (each with --threads torch threads)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "bf16-check")
    p.add_argument("--precisions", default="fp32,bf16")
    p.add_argument("--save-every", type=int, default=5000,
                   help="checkpoint cadence of each run, so that an interrupted check loses at most this many steps")
    p.add_argument("--extra", default="", help="more `redq train` options, one string")
    return p.parse_args(argv)


def run_folder(args, precision: str, seed: int) -> Path:
    return args.out / f"{precision}-s{seed}"


def finished(folder: Path, steps: int) -> bool:
    status = folder / "status.json"
    if not status.exists():
        return False
    data = json.loads(status.read_text())
    return data.get("state") == "finished" and data.get("step", 0) >= steps


def read_episodes(folder: Path) -> list[tuple[int, float]]:
    with open(folder / "episodes.csv", newline="") as fh:
        return [(int(r["step"]), float(r["return"])) for r in csv.DictReader(fh)]


def train(args, precision: str, seed: int) -> tuple[str, int, int]:
    folder = run_folder(args, precision, seed)
    if folder.exists() and finished(folder, args.steps):
        return precision, seed, 0
    if folder.exists():  # an interrupted earlier attempt: continue it in place
        cmd = [sys.executable, "-m", "redq_cli", "resume", str(folder), "--steps", str(args.steps), "--quiet"]
    else:
        cmd = [sys.executable, "-m", "redq_cli", "train", args.env, "--algo", args.algo, "-N", str(args.N),
               "-M", str(args.M), "-G", str(args.G), "--steps", str(args.steps), "--seed", str(seed),
               "--start-steps", str(args.start_steps), "--precision", precision, "--threads", str(args.threads),
               "--eval-every", "0", "--save-every", str(args.save_every), "--name", folder.name,
               "--runs-dir", str(args.out), "--quiet", *args.extra.split()]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:
        print(f"{precision} seed {seed} failed ({proc.returncode}): {proc.stderr.strip()[-400:]}", file=sys.stderr)
    return precision, seed, proc.returncode


def summarise(args, precisions, seeds) -> dict:
    summary = {"settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "runs": {}}
    for precision in precisions:
        finals = {}
        for seed in seeds:
            rows = read_episodes(run_folder(args, precision, seed))
            finals[seed] = statistics.fmean(r for _, r in rows[-args.last:])
        values = list(finals.values())
        summary["runs"][precision] = {
            "final_by_seed": finals, "mean": statistics.fmean(values),
            "std": statistics.stdev(values) if len(values) > 1 else 0.0, "min": min(values), "max": max(values)}
    if {"fp32", "bf16"} <= set(summary["runs"]):
        a, b = summary["runs"]["fp32"], summary["runs"]["bf16"]
        summary["bf16_mean_within_fp32_range"] = a["min"] <= b["mean"] <= a["max"]
        summary["fp32_mean_within_bf16_range"] = b["min"] <= a["mean"] <= b["max"]
        summary["match"] = summary["bf16_mean_within_fp32_range"] and summary["fp32_mean_within_bf16_range"]
    return summary


def main(argv=None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    precisions = args.precisions.split(",")
    jobs = [(p, s) for s in seeds for p in precisions]
    with ThreadPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(lambda job: train(args, *job), jobs))
    if any(rc != 0 for _, _, rc in results):
        return 1
    summary = summarise(args, precisions, seeds)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"final return = mean of the last {args.last} training episodes, per seed")
    for precision, r in summary["runs"].items():
        per_seed = ", ".join(f"s{s}: {v:.1f}" for s, v in r["final_by_seed"].items())
        print(f"{precision:>5}: mean {r['mean']:.1f} +- {r['std']:.1f} (range {r['min']:.1f}..{r['max']:.1f}); {per_seed}")
    if "match" in summary:
        print(f"bf16 mean within fp32 seed range: {summary['bf16_mean_within_fp32_range']}; "
              f"fp32 mean within bf16 seed range: {summary['fp32_mean_within_bf16_range']}; "
              f"match: {summary['match']}")
    print(f"curves: {plot_curves(args, precisions, seeds)}")
    return 0


def plot_curves(args, precisions, seeds) -> Path:
    """Trailing mean (--last episodes) of training returns per precision: mean over seeds, band min..max."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    first_episode = min(read_episodes(run_folder(args, p, s))[0][0] for p in precisions for s in seeds)
    grid = np.linspace(first_episode, args.steps, 200)  # every seed has a value from its first episode on
    fig, ax = plt.subplots(figsize=(7, 4))
    for precision in precisions:
        curves = []
        for seed in seeds:
            rows = read_episodes(run_folder(args, precision, seed))
            steps = np.array([s for s, _ in rows], dtype=float)
            returns = np.array([r for _, r in rows])
            smooth = np.array([returns[max(0, i + 1 - args.last): i + 1].mean() for i in range(len(returns))])
            curves.append(np.interp(grid, steps, smooth))
        curves = np.array(curves)
        line, = ax.plot(grid, curves.mean(axis=0), label=f"{precision} ({len(seeds)} seeds)")
        ax.fill_between(grid, curves.min(axis=0), curves.max(axis=0), alpha=0.2,
                        color=line.get_color())
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"training return, trailing mean of {args.last} episodes")
    ax.set_title(f"{args.algo.upper()} N={args.N} M={args.M} G={args.G} on {args.env}: band = min..max over seeds")
    ax.legend()
    ax.grid(alpha=0.3)
    path = args.out / "curves.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
