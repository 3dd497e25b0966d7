"""Did a change slow the default down? `redq bench` from an older checkout and from this tree, each
preset on its defaults, in alternating rounds on one core: numerics_guard.py's twin for speed.

    git worktree add /tmp/redq-old d4caf92      # any older checkout
    python bench/speed_guard.py --baseline-src /tmp/redq-old --rounds 5 --json out.json

Each run is `python -m redq_cli bench ENV --algo PRESET --threads 1 --no-rss-1m --json` with
PYTHONPATH at one tree, pinned with taskset to `--core`; the trees swap order every round. A preset
holds when the median of its per-round ratios (this tree / baseline, env steps/s) is at least 1, or
when 1 lies within the rounds' range of ratios.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import common

ROOT = Path(__file__).resolve().parents[1]


def bench_once(tree: Path, env: str, preset: str, steps: int, core: int) -> float:
    argv = [sys.executable, "-m", "redq_cli", "bench", env, "--algo", preset, "--threads", "1"]
    argv += ["--no-rss-1m", "--steps", str(steps), "--json"]
    if "--no-floor" in help_text(tree):
        argv.append("--no-floor")  # the floor is timed outside the step; older trees lack it
    if shutil.which("taskset"):
        argv = ["taskset", "-c", str(core), *argv]
    environment = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=tree, env=environment)
    if proc.returncode != 0:
        raise SystemExit(f"redq bench failed in {tree}: {proc.stderr.strip()[-400:]}")
    return float(json.loads(proc.stdout)["env_steps_per_s"])


_HELP: dict[Path, str] = {}


def help_text(tree: Path) -> str:
    if tree not in _HELP:
        argv = [sys.executable, "-m", "redq_cli", "bench", "--help"]
        environment = {**os.environ, "PYTHONPATH": str(tree), "COLUMNS": "200"}
        _HELP[tree] = subprocess.run(
            argv, capture_output=True, text=True, env=environment, cwd=tree
        ).stdout
    return _HELP[tree]


def main(argv=None) -> int:
    p = common.make_parser(__doc__)
    p.add_argument("--baseline-src", type=Path, required=True, help="the older checkout")
    p.add_argument("--env", default="lunar", help="env alias [default: lunar]")
    p.add_argument(
        "--presets", default="sac,redq,droq,crossq", help="[default: sac,redq,droq,crossq]"
    )
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds [default: 5]")
    p.add_argument("--steps", type=int, default=20, help="redq bench --steps [default: 20]")
    p.add_argument("--core", type=int, default=0, help="the core taskset pins to [default: 0]")
    p.add_argument("--json", type=Path, help="also write the results here")
    args = p.parse_args(argv)
    trees = {"baseline": args.baseline_src.resolve(), "this tree": ROOT}
    rows = {}
    for preset in args.presets.split(","):
        rates: dict[str, list[float]] = {name: [] for name in trees}
        for round_no in range(args.rounds):
            order = list(trees) if round_no % 2 == 0 else list(reversed(trees))
            for name in order:
                rates[name].append(bench_once(trees[name], args.env, preset, args.steps, args.core))
        ratios = [new / old for new, old in zip(rates["this tree"], rates["baseline"])]
        median = statistics.median(ratios)
        holds = median >= 1.0 or min(ratios) <= 1.0 <= max(ratios)
        rows[preset] = {"env_steps_per_s": rates, "ratios": ratios, "median_ratio": median}
        rows[preset]["holds"] = holds
        common.log(
            f"{preset}: this tree / baseline {median:.3f} (rounds {min(ratios):.3f}-"
            f"{max(ratios):.3f}); baseline {statistics.median(rates['baseline']):.2f}, this tree "
            f"{statistics.median(rates['this tree']):.2f} env steps/s: "
            + ("holds" if holds else "SLOWER")
        )
    if args.json:
        settings = {**vars(args), "baseline_src": str(args.baseline_src), "json": str(args.json)}
        common.write_json(args.json, common.results_document(settings, presets=rows))
    return 0 if all(row["holds"] for row in rows.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
