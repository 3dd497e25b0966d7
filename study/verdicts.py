"""Three-way verdicts on the report's claims, each with the test behind it and what would decide it.

    python3 study/verdicts.py lunar|bipedal [--from DIR] [--json FILE] [--markdown FILE]

Reads the finished records in <DIR>/runs (default docs/results/<env>), the rate file beside them and
final-evals.json (the committed 100-episode evaluations, final_evals.py). A claim says a
configuration X does better than Y. Its test is the probability of improvement P(X > Y) (Agarwal et
al. 2021: every pair of an X run and a Y run, ties half) with its 95% percentile-bootstrap interval,
on one primary measure; the others are shown beside it. The measures, all at equal budgets (runs of
another budget are left out and counted):
- the trailing-100 training return at fixed steps (LunarLander 25k, 50k, 100k; BipedalWalker 100k,
  300k, 500k), a run's last complete 100 episodes before the step;
- the area under that curve to the budget, as its mean over a 1,000-step grid ("learns faster");
- the final policy's mean return over 100 deterministic episodes.
The verdict is *reproduced* when the interval lies above 0.5, *contradicted* when it lies below, and
*inconclusive* otherwise, or with fewer than 5 runs of either (MIN_RUNS). An inconclusive verdict
names the seeds that would make its interval's half-width smaller than its distance from 0.5 at the
effect measured (the half-width shrinks as 1/sqrt(runs); at least 10 runs each), and their
core-hours on the rate clock.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from redq_cli.analysis.stats import improvement_estimate
from redq_cli.runs.csv_logs import read_csv_rows

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
FIXED_STEPS = {"lunar": (25_000, 50_000, 100_000), "bipedal": (100_000, 300_000, 500_000)}
BUDGET = {"lunar": 100_000, "bipedal": 500_000}
WINDOW = 100  # episodes of the trailing return, as the report's curves
GRID = 1_000  # steps between the points whose mean is the area under the curve
MAX_SEEDS = 40  # beyond this, "more than 40 seeds each": the effect is too close to none to chase
# Fewer runs than this on either side decide nothing: a percentile bootstrap of 2 runs has a handful
# of distinct resamples, and 2 runs that both beat every run of the other give the interval [1, 1].
MIN_RUNS = 5


@dataclass(frozen=True)
class Claim:
    claim: str  # the report's words, shortened
    x: str  # experiment ids: X is claimed better than Y
    y: str
    primary: str  # "auc", "final eval" or "return at <steps>"


CLAIMS = {
    "lunar": (
        Claim(
            "REDQ learns faster than SAC (α=0.05)",
            "REDQ_alpha0.05_N5_G5_M2",
            "SAC_alpha0.05",
            "auc",
        ),
        Claim(
            "REDQ learns faster than SAC (α=0.2)", "REDQ_alpha0.2_N5_G5_M2", "SAC_alpha0.2", "auc"
        ),
        Claim("α=0.2 helps SAC learn LunarLander", "SAC_alpha0.2", "SAC_alpha0.05", "auc"),
        Claim(
            "α=0.2 helps REDQ learn LunarLander",
            "REDQ_alpha0.2_N5_G5_M2",
            "REDQ_alpha0.05_N5_G5_M2",
            "auc",
        ),
    ),
    "bipedal": (
        Claim(
            "REDQ learns faster than SAC (α=0.05)",
            "REDQ_alpha0.05_N5_G5_M2",
            "SAC_alpha0.05",
            "auc",
        ),
        Claim("α=0.2 hurts SAC on BipedalWalker", "SAC_alpha0.05", "SAC_alpha0.2", "auc"),
    ),
}


@dataclass(frozen=True)
class Run:
    name: str
    experiment_id: str
    seed: int
    budget: int
    steps: np.ndarray  # each episode's end step
    returns: np.ndarray


def read_run(folder: Path) -> Run | None:
    """A finished record's episodes, or None for a carried (unfinished) one."""
    status = json.loads((folder / "status.json").read_text())
    if status.get("state") != "finished":
        return None
    config = json.loads((folder / "config.json").read_text())
    rows = read_csv_rows(folder / "episodes.csv")  # the tool's reader: bad rows warned of, skipped
    return Run(
        folder.name,
        config["experiment_id"],
        int(config["seed"]),
        int(status["steps"]),
        np.array([int(r["step"]) for r in rows]),
        np.array([float(r["return"]) for r in rows]),
    )


def trailing_return(run: Run, step: int) -> float:
    """Mean return of the last WINDOW episodes that ended by `step` (fewer early on)."""
    done = int(np.searchsorted(run.steps, step, side="right"))
    return float(np.mean(run.returns[max(0, done - WINDOW) : done])) if done else math.nan


def area_under_curve(run: Run, budget: int) -> float:
    values = [trailing_return(run, s) for s in range(GRID, budget + 1, GRID)]
    return float(np.nanmean(values))


def measures(run: Run, env: str, final_evals: dict) -> dict[str, float]:
    found = {
        f"return at {s // 1000}k": trailing_return(run, s)
        for s in FIXED_STEPS[env]
        if s <= run.budget
    }
    found["auc"] = area_under_curve(run, run.budget)
    if run.name in final_evals:
        found["final eval"] = float(final_evals[run.name]["mean_return"])
    return found


def rate_key(experiment_id: str, seconds_per_step: dict) -> str | None:
    """The rate file's entry for a configuration: alpha's value does not change the cost of a
    step."""
    if experiment_id in seconds_per_step:
        return experiment_id
    algo, _, rest = experiment_id.partition("_alpha")
    tail = rest.partition("_")[2]
    for key in seconds_per_step:
        k_algo, _, k_rest = key.partition("_alpha")
        if k_algo == algo and k_rest.partition("_")[2] == tail and "auto" not in rest + k_rest:
            return key
    return None


def decide(claim: Claim, runs: list[Run], env: str, final_evals: dict, rates: dict) -> dict:
    budget = BUDGET[env]
    xs = [r for r in runs if r.experiment_id == claim.x and r.budget == budget]
    ys = [r for r in runs if r.experiment_id == claim.y and r.budget == budget]
    other = sum(r.experiment_id in (claim.x, claim.y) and r.budget != budget for r in runs)
    x_m = [measures(r, env, final_evals) for r in xs]
    y_m = [measures(r, env, final_evals) for r in ys]
    tests = {}
    for name in dict.fromkeys(k for m in x_m + y_m for k in m):
        x = [m[name] for m in x_m if name in m and not math.isnan(m[name])]
        y = [m[name] for m in y_m if name in m and not math.isnan(m[name])]
        if x and y:
            est = improvement_estimate([(np.array(x), np.array(y))])
            tests[name] = {
                "p": est.value,
                "lo": est.lo,
                "hi": est.hi,
                "x_runs": len(x),
                "y_runs": len(y),
            }
    test = tests.get(claim.primary)
    verdict, needed = "inconclusive", None
    enough = test is not None and min(test["x_runs"], test["y_runs"]) >= MIN_RUNS
    if enough and test["lo"] > 0.5:
        verdict = "reproduced"
    elif enough and test["hi"] < 0.5:
        verdict = "contradicted"
    else:
        needed = seeds_to_decide(claim, test, len(xs), len(ys), budget, rates)
    return {
        "claim": claim.claim,
        "x": claim.x,
        "y": claim.y,
        "budget": budget,
        "primary": claim.primary,
        "verdict": verdict,
        "tests": tests,
        "x_runs": [r.name for r in xs],
        "y_runs": [r.name for r in ys],
        "left_out_other_budget": other,
        "to_decide": needed,
    }


def seeds_to_decide(
    claim: Claim, test: dict | None, nx: int, ny: int, budget: int, rates: dict
) -> dict:
    runs = max(nx, ny, 1)
    if test and test["lo"] is not None and abs(test["p"] - 0.5) > 1e-9:
        half_width = (test["hi"] - test["lo"]) / 2
        runs = math.ceil(runs * (half_width / abs(test["p"] - 0.5)) ** 2)
    each = min(max(runs, 10, nx + 1, ny + 1), MAX_SEEDS + 1)
    seconds = rates.get("seconds_per_step", {})
    hours, unknown = 0.0, []
    for exp, have in ((claim.x, nx), (claim.y, ny)):
        key = rate_key(exp, seconds)
        if key is None:
            unknown.append(exp)
        else:
            hours += max(0, each - have) * budget * seconds[key] / 3600
    return {
        "runs_each": each,
        "more_than_max": each > MAX_SEEDS,
        "new_runs": {claim.x: max(0, each - nx), claim.y: max(0, each - ny)},
        "core_hours": round(hours, 1),
        "no_rate_for": unknown,
    }


def line(v: dict) -> str:
    """One table row: claim | verdict | evidence."""
    t = v["tests"].get(v["primary"])
    if t is None:
        evidence = f"no runs of both at {v['budget'] // 1000}k"
    else:
        interval = f"[{t['lo']:.2f}, {t['hi']:.2f}]" if t["lo"] is not None else "(no interval)"
        evidence = (
            f"P(better) by {v['primary']} {t['p']:.2f} {interval}, "
            f"{t['x_runs']} against {t['y_runs']} runs at {v['budget'] // 1000}k"
        )
        others = [f"{k} {s['p']:.2f}" for k, s in v["tests"].items() if k != v["primary"]]
        evidence += "; " + ", ".join(others) if others else ""
    if v["left_out_other_budget"]:
        evidence += f" ({v['left_out_other_budget']} runs of another budget left out)"
    if v["to_decide"]:
        d = v["to_decide"]
        if d["more_than_max"]:
            evidence += f"; to decide: more than {MAX_SEEDS} runs each (an effect this small)"
        else:
            new = " and ".join(f"{n} of {exp}" for exp, n in d["new_runs"].items() if n)
            evidence += (
                f"; to decide: {d['runs_each']} runs each "
                f"({new} more, {d['core_hours']} core-hours)"
            )
    return f"| {v['claim']} | **{v['verdict']}** | {evidence} |"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", choices=sorted(CLAIMS))
    parser.add_argument("--from", dest="source", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--markdown", type=Path, default=None)
    args = parser.parse_args(argv)
    source = args.source or RESULTS / args.env
    runs = [
        r
        for p in sorted((source / "runs").iterdir())
        if not p.name.startswith(".")
        if (r := read_run(p)) is not None
    ]
    evals_file, rates_file = source / "final-evals.json", source / "rates-amd-epyc.json"
    final_evals = json.loads(evals_file.read_text()) if evals_file.is_file() else {}
    rates = json.loads(rates_file.read_text()) if rates_file.is_file() else {}
    verdicts = [decide(c, runs, args.env, final_evals, rates) for c in CLAIMS[args.env]]
    table = (
        "\n".join(
            [
                "| the report's claim | verdict | evidence |",
                "| --- | --- | --- |",
                *(line(v) for v in verdicts),
            ]
        )
        + "\n"
    )
    if args.json:
        args.json.write_text(json.dumps(verdicts, indent=1, allow_nan=False) + "\n")
    if args.markdown:
        args.markdown.write_text(table)
    if not (args.json or args.markdown):
        sys.stdout.write(table)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
