"""`redq eval`: score a run's saved policy; optionally measure the critics' Q bias.

The policy is loaded and its episodes are seeded and played as policy.py
describes (`--checkpoint latest|best|STEP`, `--seed`, `--stochastic`): at a
step where training evaluated, `--episodes <eval_episodes>` reproduces that
evals.csv row. Summary: mean, std (population, ddof 0), min, max of the
returns, mean length, and the share of episodes whose return is >= the env's
solve threshold (the Gymnasium spec's reward_threshold: 200 LunarLander, 300
BipedalWalker; null when the env has none). `--bias` adds the normalised Q
bias of q_bias.py.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
from rich.console import Console
from rich.table import Table

from redq_cli.algo.envs import cut_episodes, make_env, reward_threshold
from redq_cli.analysis.policy import check_counts, choose_run, episode_seeds, load_policy, play
from redq_cli.analysis.q_bias import BiasStats, ensemble_q, q_bias
from redq_cli.errors import NotFinite, RunError
from redq_cli.formatting import now_iso
from redq_cli.runs.durable import append_line, json_text
from redq_cli.runs.read_only import outputs_home, writable_dir

RESULTS_FILE = "eval_results.jsonl"

# ---------------------------------------------------------------------------- evaluation


@dataclass
class EvalReport:
    run: str
    checkpoint: str
    step: int
    episode: int
    env_id: str
    experiment_id: str
    seed: int
    stochastic: bool
    max_steps: Optional[int]
    returns: list[float]
    lengths: list[int]
    solve_threshold: Optional[float]
    seeds: list[int] = field(default_factory=list)
    bias: Optional[BiasStats] = None

    def summary(self) -> dict[str, Any]:
        r = np.asarray(self.returns, dtype=np.float64)
        solved = None if self.solve_threshold is None else float(np.mean(r >= self.solve_threshold))
        return {
            "episodes": len(r),
            "mean_return": float(r.mean()),
            "std_return": float(r.std()),
            "min_return": float(r.min()),
            "max_return": float(r.max()),
            "mean_length": float(np.mean(self.lengths)),
            "solved_share": solved,
        }

    def to_json(self) -> dict[str, Any]:
        data = {k: v for k, v in asdict(self).items() if k != "bias"}
        data.update(self.summary())
        data["bias"] = None if self.bias is None else asdict(self.bias)
        return data


def evaluate_run(
    run_dir: Path,
    checkpoint: str = "latest",
    episodes: int = 20,
    seed: Optional[int] = None,
    stochastic: bool = False,
    bias: bool = False,
    max_steps: Optional[int] = None,
) -> EvalReport:
    """Play `episodes` seeded episodes of one checkpoint of a run (see policy.py) and summarise
    them."""
    check_counts(episodes, max_steps)
    policy = load_policy(run_dir, checkpoint)
    if bias and policy.critics is None:
        raise RunError(
            f"{run_dir} keeps only its published policy, without critics: --bias needs a checkpoint"
        )
    env = cut_episodes(make_env(policy.config.env_id, policy.config.env_kwargs), max_steps)
    seeds = episode_seeds(policy, seed, episodes)
    try:
        played = [play(env, policy, s, stochastic, record=bias) for s in seeds]
        threshold = reward_threshold(policy.config.env_id)
    finally:
        env.close()
    if not all(np.isfinite(e.ret) for e in played):  # a NaN score is no score: say so, keep nothing
        raise NotFinite(
            f"{policy.checkpoint} played episodes whose return is not a number "
            f"({', '.join(f'{e.ret:g}' for e in played[:5])}); nothing was recorded"
        )
    report = EvalReport(
        run=str(policy.run_dir),
        checkpoint=policy.checkpoint.name,
        step=policy.step,
        episode=policy.episode,
        env_id=policy.config.env_id,
        experiment_id=policy.config.experiment_id,
        seed=policy.config.seed if seed is None else seed,
        stochastic=stochastic,
        max_steps=max_steps,
        returns=[e.ret for e in played],
        lengths=[e.length for e in played],
        solve_threshold=None if threshold is None else float(threshold),
        seeds=seeds,
    )
    if bias:
        report.bias = q_bias(
            played,
            ensemble_q(policy.critics, policy.device),
            policy.config.gamma,
            policy.alpha,
            entropy_bonus=stochastic,
        )
    return report


def results_line(report: EvalReport) -> dict[str, Any]:
    """The eval_results.jsonl line of a report: when it was made, then `redq eval --json`'s
    document."""
    return {"evaluated_at": now_iso(), **report.to_json()}


def results_file(
    run_dir: Path, out: Optional[Path] = None, note: Callable[[str], None] = print
) -> tuple[Path, str]:
    """(folder, file name) that an evaluation's line is appended to: `--out` (a folder, or a .jsonl
    file), else the run's eval_results.jsonl, or redq-output/<run name>/eval_results.jsonl for a run
    the tool only reads (runs/read_only.py; `note` says so). The folder is created, and checked."""
    if out is None:
        return writable_dir(outputs_home(run_dir, note)), RESULTS_FILE
    if out.suffix.lower() == ".jsonl":
        return writable_dir(out.parent), out.name
    return writable_dir(out), RESULTS_FILE


def append_result(folder: Path, record: dict[str, Any], name: str = RESULTS_FILE) -> Path:
    """Add one line to folder/eval_results.jsonl (or `name`): appended (O_APPEND, under the
    file's lock), never by rewriting the file, so evaluations of one run at once each keep their
    line (runs/durable.py append_line)."""
    return append_line(folder, name, json_text(record, Path(folder) / name, indent=None))


# ---------------------------------------------------------------------------- the command


def evaluate_command(
    run: Optional[Path],
    runs_dir: Path,
    checkpoint: str,
    episodes: int,
    seed: Optional[int],
    stochastic: bool,
    bias: bool,
    max_steps: Optional[int],
    json_out: bool,
    out: Optional[Path] = None,
) -> dict[str, Any]:
    """`redq eval`: evaluate, append to eval_results.jsonl, print a table (or one JSON document)."""

    def note(text: str) -> None:
        print(text, file=sys.stderr if json_out else sys.stdout, flush=True)

    check_counts(episodes, max_steps)
    run_dir = choose_run(run, runs_dir, note)
    folder, name = results_file(run_dir, out, note)  # an unusable --out fails before playing
    report = evaluate_run(run_dir, checkpoint, episodes, seed, stochastic, bias, max_steps)
    data = report.to_json()
    if json_out:  # the scores first: a run folder that cannot take the result line still shows them
        print(json_text(data, "the --json document", indent=None), flush=True)
    else:
        print_table(report)
        if report.bias is not None and report.bias.note:
            note(f"note: {report.bias.note}")
    append_result(folder, results_line(report), name)
    return data


def print_table(report: EvalReport) -> None:
    s = report.summary()
    mode = "stochastic" if report.stochastic else "deterministic"
    table = Table(title=f"{report.experiment_id} on {report.env_id}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_row("checkpoint", f"{report.checkpoint} (step {report.step})")
    table.add_row("episodes", f"{s['episodes']} ({mode}, seed {report.seed})")
    table.add_row("return mean ± std", f"{s['mean_return']:.2f} ± {s['std_return']:.2f}")
    table.add_row("return min / max", f"{s['min_return']:.2f} / {s['max_return']:.2f}")
    table.add_row("mean length", f"{s['mean_length']:.1f}")
    if report.solve_threshold is None:
        table.add_row("solved", "- (env has no reward threshold)")
    else:
        table.add_row(
            f"solved (return ≥ {report.solve_threshold:g})", f"{100 * s['solved_share']:.0f}%"
        )
    b = report.bias
    if b is not None:
        if b.mean_normalised_bias is None:
            table.add_row("normalised Q bias", "-")
        else:
            table.add_row(
                "normalised Q bias mean ± std",
                f"{b.mean_normalised_bias:+.3f} ± {b.std_normalised_bias:.3f}",
            )
            table.add_row(
                "mean Q / mean return-to-go", f"{b.mean_q:.2f} / {b.mean_return_to_go:.2f}"
            )
        table.add_row(
            "bias pairs (entropy bonus)", f"{b.pairs} ({'yes' if b.entropy_bonus else 'no'})"
        )
    Console().print(table)
