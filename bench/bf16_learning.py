"""Does bf16 learn like fp32? Trains seeds x {fp32, bf16} with `redq sweep` and compares final
returns.

The full check from issue 5 (hours on the 2-core development machine; days
for REDQ N=10 G=20):

    python bench/bf16_learning.py --env lunar -N 5 -G 5 --seeds 0,1,2 --steps 100000 --last 100

A reduced check that fits in about half an hour on 2 shared cores:

    python bench/bf16_learning.py --env Pendulum-v1 -N 5 -G 5 --seeds 0,1,2 --steps 6000 \
        --start-steps 1000 --last 10 --workers 6 --out runs/bf16-check-pendulum

Each precision is one `redq sweep` over the seeds, in the sweep folder
<out>/<precision>/ (its log in <out>/<precision>.log); the two sweeps run at
the same time, each with half of --workers (at least one). Skipping finished runs, resuming
interrupted ones from their latest checkpoint (every --save-every steps) and
starting missing ones is the sweep's own planning, so the script can be
stopped and re-run with the same command. (Folders of this script's earlier
versions, <out>/<precision>-s<seed>, are not reused.)

The verdict follows the issue: bf16 and fp32 "match" when each one's mean
final return (per seed the mean of its last --last training episodes, the
package's `trailing_mean`; then the mean over seeds) lies within the other's
seed range (min..max over seeds). It prints a table and writes summary.json
and curves.png (fp32 and bf16 curves, band min..max over seeds).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
from pathlib import Path

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import numpy as np
from common import ROOT, make_parser, results_document, write_json

from redq_cli.analysis.curves import common_grid, hold_on_grid, trailing_mean
from redq_cli.analysis.listing import RunRecord, load_runs
from redq_cli.sweep.grid import parse_seeds  # the sweep's own reading of --seeds


def parse_args(argv=None):
    p = make_parser(__doc__)
    p.add_argument("--env", default="lunar", help="env alias or Gymnasium id [default: lunar]")
    p.add_argument("--algo", default="redq", help="preset [default: redq]")
    p.add_argument("-N", type=int, default=5, help="critics [default: 5]")
    p.add_argument("-M", type=int, default=2, help="target-subset size [default: 2]")
    p.add_argument("-G", type=int, default=5, help="critic updates per env step [default: 5]")
    p.add_argument(
        "--seeds", default="0,1,2", help="as for redq sweep: 0-3, 0,5,9 [default: 0,1,2]"
    )
    p.add_argument("--steps", type=int, default=100_000, help="env steps per run [default: 100000]")
    p.add_argument(
        "--start-steps", type=int, default=5000, help="random steps first [default: 5000]"
    )
    p.add_argument(
        "--last", type=int, default=100, help="episodes in the final-return mean [default: 100]"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="runs at once over both precisions (each with --threads torch threads) [default: 2]",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads per run [default: 1]")
    p.add_argument(
        "--out", type=Path, default=ROOT / "runs" / "bf16-check", help="[default: runs/bf16-check]"
    )
    p.add_argument("--precisions", default="fp32,bf16", help="[default: fp32,bf16]")
    p.add_argument(
        "--save-every",
        type=int,
        default=5000,
        help="checkpoint cadence of each run, so that an interrupted check loses at most this many "
        "steps [default: 5000]",
    )
    p.add_argument(
        "--extra", default="", help="more `redq train` options, one string [default: none]"
    )
    return p.parse_args(argv)


def sweep_folder(args, precision: str) -> Path:
    return args.out / precision


def sweep_command(args, precision: str, workers: int) -> list[str]:
    """The `redq sweep` of one precision: every seed of the configuration, evaluations off."""
    return [
        sys.executable,
        "-m",
        "redq_cli",
        "sweep",
        "--algo",
        args.algo,
        "--env",
        args.env,
        "-N",
        str(args.N),
        "-M",
        str(args.M),
        "-G",
        str(args.G),
        "--seeds",
        args.seeds,
        "--steps",
        str(args.steps),
        "--runs-dir",
        str(args.out),
        "--name",
        precision,
        "--workers",
        str(workers),
        "--threads",
        str(args.threads),
        "--precision",
        precision,
        "--start-steps",
        str(args.start_steps),
        "--eval-every",
        "0",
        "--save-every",
        str(args.save_every),
        *args.extra.split(),
    ]


def run_sweeps(args, precisions: list[str]) -> dict[str, int]:
    """Both precisions' sweeps at once; their exit codes (0: every run finished)."""
    workers = max(1, args.workers // len(precisions))
    procs = {}
    for precision in precisions:
        log = open(args.out / f"{precision}.log", "a")
        procs[precision] = (
            subprocess.Popen(
                sweep_command(args, precision, workers),
                cwd=ROOT,
                stdout=log,
                stderr=subprocess.STDOUT,
            ),
            log,
        )
    codes = {}
    for precision, (proc, log) in procs.items():
        codes[precision] = proc.wait()
        log.close()
        if codes[precision] != 0:
            print(
                f"{precision}: redq sweep exited with {codes[precision]}; see {log.name}",
                file=sys.stderr,
            )
    return codes


def runs_by_seed(args, precision: str) -> dict[int, RunRecord]:
    return {
        int(r.seed): r for r in load_runs([sweep_folder(args, precision)]) if r.seed is not None
    }


def final_return(record: RunRecord, last: int) -> float:
    return float(trailing_mean(record.episodes["return"], last)[-1])


def summarise(args, precisions, seeds) -> dict:
    summary = {
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "runs": {},
    }
    for precision in precisions:
        runs = runs_by_seed(args, precision)
        finals = {seed: final_return(runs[seed], args.last) for seed in seeds}
        values = list(finals.values())
        summary["runs"][precision] = {
            "final_by_seed": finals,
            "mean": statistics.fmean(values),
            "std": statistics.stdev(values) if len(values) > 1 else 0.0,
            "min": min(values),
            "max": max(values),
        }
    if {"fp32", "bf16"} <= set(summary["runs"]):
        a, b = summary["runs"]["fp32"], summary["runs"]["bf16"]
        summary["bf16_mean_within_fp32_range"] = a["min"] <= b["mean"] <= a["max"]
        summary["fp32_mean_within_bf16_range"] = b["min"] <= a["mean"] <= b["max"]
        summary["match"] = (
            summary["bf16_mean_within_fp32_range"] and summary["fp32_mean_within_bf16_range"]
        )
    return summary


def main(argv=None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = parse_seeds(args.seeds)
    precisions = args.precisions.split(",")
    if any(code != 0 for code in run_sweeps(args, precisions).values()):
        return 1
    summary = summarise(args, precisions, seeds)
    document = results_document(summary.pop("settings"), **summary)
    write_json(args.out / "summary.json", document)
    print(f"final return = mean of the last {args.last} training episodes, per seed")
    for precision, r in summary["runs"].items():
        per_seed = ", ".join(f"s{s}: {v:.1f}" for s, v in r["final_by_seed"].items())
        print(
            f"{precision:>5}: mean {r['mean']:.1f} +- {r['std']:.1f} "
            f"(range {r['min']:.1f}..{r['max']:.1f}); {per_seed}"
        )
    if "match" in summary:
        print(
            f"bf16 mean within fp32 seed range: {summary['bf16_mean_within_fp32_range']}; "
            f"fp32 mean within bf16 seed range: {summary['fp32_mean_within_bf16_range']}; "
            f"match: {summary['match']}"
        )
    print(f"curves: {plot_curves(args, precisions, seeds)}")
    return 0


def plot_curves(args, precisions, seeds) -> Path:
    """Trailing mean (--last episodes) of training returns per precision: mean over seeds, band
    min..max.

    Each seed's curve is held on a common grid as `redq plot` holds it (its
    latest value), from the earliest first episode to the last.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {p: runs_by_seed(args, p) for p in precisions}
    grid = common_grid([runs[p][s].episodes["step"] for p in precisions for s in seeds], 200)
    fig, ax = plt.subplots(figsize=(7, 4))
    for precision in precisions:
        curves = np.array(
            [
                hold_on_grid(
                    runs[precision][s].episodes["step"],
                    trailing_mean(runs[precision][s].episodes["return"], args.last),
                    grid,
                )
                for s in seeds
            ]
        )
        (line,) = ax.plot(
            grid, np.nanmean(curves, axis=0), label=f"{precision} ({len(seeds)} seeds)"
        )
        ax.fill_between(
            grid,
            np.nanmin(curves, axis=0),
            np.nanmax(curves, axis=0),
            alpha=0.2,
            color=line.get_color(),
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"training return, trailing mean of {args.last} episodes")
    ax.set_title(
        f"{args.algo.upper()} N={args.N} M={args.M} G={args.G} on {args.env}: "
        "band = min..max over seeds"
    )
    ax.legend()
    ax.grid(alpha=0.3)
    path = args.out / "curves.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
