"""The 100-episode final evaluations of the study's records, kept as committed data beside them.

    python3 study/final_evals.py lunar|bipedal [--episodes 100] [--check] [--results DIR]

Each finished record with a published policy is scored by `redq eval RUN --episodes 100 --json`
(deterministic actions, episode i reset with seed 10000000 + 1000*seed + i, so its first 5 episodes
are the run's last training evaluation): the protocol rl-baselines3-zoo's table reports. An
episode's return depends on the CPU kind it ran on, so the results are data, not something a remake
recomputes: docs/results/<env>/final-evals.json keeps, per record, the policy it scored (step and
sha256, from policy.json), the CPU kind and commit it ran on, and every episode's return and length.
A record already there with the same policy is left alone; a new or changed policy is scored and
written (made, then renamed into place). A record that kept no policy is scored with its rerun's
(reruns/, when reruns.json found the two runs identical). --check scores nothing and exits 1 naming
each record without a current entry.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


def published_policy(run: Path) -> dict | None:
    """The published policy's step and sha256 when the record is finished and keeps one, else
    None."""
    try:
        status = json.loads((run / "status.json").read_text())
        policy = json.loads((run / "policy.json").read_text())
    except (OSError, ValueError):
        return None
    if status.get("state") != "finished" or not (run / "policy.pt").is_file():
        return None
    return {"step": policy["step"], "sha256": policy["sha256"]}


def identical_reruns(env_dir: Path) -> dict[str, Path]:
    """Records that kept no policy, by name -> their rerun in reruns/ where reruns.json found the
    two identical in every column but the wall clock (rerun_check.py): the rerun's policy is
    theirs."""
    checks = env_dir / "reruns.json"
    found = {}
    for check in json.loads(checks.read_text()) if checks.is_file() else []:
        original, rerun = env_dir / check["original"], env_dir / check["rerun"]
        identical = check["episodes.csv"]["identical"] and check["evals.csv"]["identical"]
        if identical and published_policy(original) is None and published_policy(rerun):
            found[original.name] = rerun
    return found


def score(run: Path, episodes: int) -> dict:
    """`redq eval` over `episodes` deterministic episodes; its eval_results.jsonl goes to a temp
    folder."""
    with tempfile.TemporaryDirectory() as out:
        made = subprocess.run(
            ["redq", "eval", str(run), "--episodes", str(episodes), "--json", "--out", out],
            capture_output=True,
            text=True,
        )
    if made.returncode != 0:
        raise SystemExit(f"error: redq eval {run.name} failed: {made.stderr.strip()[-500:]}")
    result = json.loads(made.stdout)
    return {
        key: result[key]
        for key in (
            "episodes",
            "seed",
            "returns",
            "lengths",
            "mean_return",
            "std_return",
            "solved_share",
        )
    }


def machine() -> dict:
    from redq_cli.cpu_kind import cpu_kind  # the label status.json records

    commit = subprocess.run(
        ["git", "-C", str(Path(__file__).resolve().parent), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    return {"cpu_kind": cpu_kind()["label"], "commit": commit or None}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", choices=["lunar", "bipedal"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument(
        "--check", action="store_true", help="score nothing; name the records without one"
    )
    parser.add_argument("--results", type=Path, default=RESULTS, help="[default: docs/results]")
    args = parser.parse_args(argv)
    if not 1 <= args.episodes <= 1000:
        raise SystemExit("error: --episodes must be in [1, 1000]")
    target = args.results / args.env / "final-evals.json"
    kept = json.loads(target.read_text()) if target.is_file() else {}
    runs = sorted(
        p for p in (args.results / args.env / "runs").iterdir() if not p.name.startswith(".")
    )
    scored_from = {run.name: run for run in runs} | identical_reruns(args.results / args.env)
    wanted = {
        name: policy for name, run in scored_from.items() if (policy := published_policy(run))
    }
    stale = [
        name
        for name, policy in wanted.items()
        if kept.get(name, {}).get("policy") != policy or kept[name].get("episodes") != args.episodes
    ]
    if args.check:
        for name in stale:
            print(
                f"error: {name} has no current {args.episodes}-episode evaluation", file=sys.stderr
            )
        return 1 if stale else 0
    where = machine()
    for i, name in enumerate(stale, 1):
        run = scored_from[name]
        entry = {
            "policy": wanted[name],
            "record": f"{run.parent.name}/{run.name}",
            **score(run, args.episodes),
            **where,
        }
        kept[name] = entry
        print(
            f"[{i}/{len(stale)}] {name}: {entry['mean_return']:.1f} ± {entry['std_return']:.1f} "
            f"over {args.episodes} episodes",
            flush=True,
        )
        # written after every record, so an interrupted pass keeps what it scored
        made = target.with_name(f".{target.name}.tmp")
        made.write_text(json.dumps(dict(sorted(kept.items())), indent=1, allow_nan=False) + "\n")
        os.replace(made, target)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
