"""`redq plot`'s summary as text: the table's cells, Markdown or rich, and the one JSON document of
--json.

The rows and their statistics come from summary.py.
"""

from __future__ import annotations

import sys
from typing import Any, Optional

import numpy as np
from rich.console import Console
from rich.table import Table

from redq_cli.algo.envs import RANDOM_POLICY_RETURNS, reward_threshold
from redq_cli.analysis.rate_clock import RateClock, hours_check, hours_check_markdown
from redq_cli.analysis.stats import BOOTSTRAP_SAMPLES, BOOTSTRAP_SEED, LEVEL, Estimate, Reach
from redq_cli.analysis.summary import SummaryRow, pooled_rows, summarize
from redq_cli.errors import Warn
from redq_cli.formatting import hours_label
from redq_cli.runs.durable import json_text

# ---------------------------------------------------------------------------- table cells


def setup_label(setup: dict[str, Any]) -> str:
    """Threads @ host (CPU): hours depend on the CPU, and machines are often all called something
    like `vm`."""
    threads, cpu = setup.get("threads"), setup.get("cpu")
    return f"{threads if threads else '?'} @ {setup.get('host') or '?'}" + (
        f" ({cpu})" if cpu else ""
    )


def seeds_note(n: int) -> str:
    """What a percentile-bootstrap interval over n runs is: for two runs exactly their range."""
    return f"n={n} (= range)" if n == 2 else f"n={n}"


def _estimate_cell(e: Estimate, digits: int) -> str:
    if e.lo is None:
        return f"{e.value:.{digits}f} (n = {e.n}, no interval)"
    return f"{e.value:.{digits}f} [{e.lo:.{digits}f}, {e.hi:.{digits}f}] {seeds_note(e.n)}"


def _steps(v: float) -> str:
    return f"{v:,.0f}"


def reach_cell(reach: Reach, fmt) -> str:
    """'52,000 (41,000–60,000) 3/4': median (range of those that got there), runs that got there of
    all."""
    if reach.reached == 0:
        return f"not reached (0/{reach.runs})"
    median = "> budget" if reach.median is None else fmt(reach.median)
    span = (
        fmt(reach.first) if reach.first == reach.last else f"{fmt(reach.first)}–{fmt(reach.last)}"
    )
    return f"{median} ({span}) {reach.reached}/{reach.runs}"


def threshold_columns(rows: list[SummaryRow], thresholds: Optional[list[float]]) -> int:
    return len(thresholds) if thresholds else max((len(r.reaches) for r in rows), default=0)


def summary_headers(
    rows,
    metric: str,
    band: str,
    smooth: int,
    baseline: Optional[str],
    thresholds: Optional[list[float]],
    clock: Optional[RateClock] = None,
) -> list[str]:
    what = f"final last-{smooth} return" if metric == "train" else "final eval return"
    interval = "mean ± std" if band == "std" else "mean [95% CI]"
    headers = ["env", "configuration", "runs", f"{what}, {interval}", "IQM [95% CI]"]
    if baseline:
        headers.append(f"P(better than {baseline}) [95% CI]")
    for i in range(threshold_columns(rows, thresholds)):
        target = f"{thresholds[i]:g}" if thresholds else "solve"
        hours = f"hours to {target} at the {clock.cpu} rates" if clock else f"hours to {target}"
        headers += [f"steps to {target}: median (range) reached", f"{hours}: median (range)"]
    predicted = [f"train hours at the {clock.cpu} rates"] if clock else []
    return headers + [
        "train hours (measured)" if clock else "train hours",
        *predicted,
        "threads @ machine",
    ]


def mean_std_cell(hours: list[float]) -> str:
    if not hours:
        return "-"
    std = float(np.std(hours, ddof=1)) if len(hours) > 1 else 0.0
    return f"{np.mean(hours):.2f} ± {std:.2f}"


def summary_cells(
    row: SummaryRow,
    band: str,
    baseline: Optional[str],
    columns: int,
    explicit: bool,
    clock: Optional[RateClock] = None,
) -> list[str]:
    pooled = row.final_band is None
    if pooled:
        final = "-"
    else:
        mean, lo, hi = row.final_band
        final = (
            f"{mean:.1f} ± {hi - mean:.1f}"
            if band == "std"
            else f"{mean:.1f} [{lo:.1f}, {hi:.1f}] {seeds_note(len(row.runs))}"
        )
    cells = [
        row.env_id,
        row.experiment_id,
        str(len(row.runs)),
        final,
        _estimate_cell(row.iqm, 2 if pooled else 1),
    ]
    if baseline:
        if row.is_baseline:
            cells.append("baseline")
        elif row.improvement is None:
            cells.append(f"no {baseline} runs here")
        elif row.improvement.lo is None:
            cells.append(f"{row.improvement.value:.2f} (one run each, no interval)")
        else:
            e = row.improvement
            cells.append(f"{e.value:.2f} [{e.lo:.2f}, {e.hi:.2f}]")
    for i in range(columns):
        if i < len(row.reaches):
            reach = row.reaches[i]
            suffix = "" if explicit else f" @ {reach.threshold:g}"
            cells += [
                reach_cell(reach.steps, _steps) + suffix,
                reach_cell(reach.hours, hours_label),
            ]
        else:
            cells += ["-" if pooled else "no threshold", "-"]
    cells.append(mean_std_cell(row.hours))
    if clock:
        cells.append(mean_std_cell(row.predicted_hours))
    cells.append(", ".join(dict.fromkeys(setup_label(s) for s in row.setups)) or "-")
    return cells


def table_cells(
    rows: list[SummaryRow],
    band: str,
    baseline: Optional[str],
    thresholds: Optional[list[float]],
    clock: Optional[RateClock] = None,
) -> list[list[str]]:
    columns = threshold_columns(rows, thresholds)
    return [summary_cells(r, band, baseline, columns, bool(thresholds), clock) for r in rows]


def render_markdown(headers: list[str], cells: list[list[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    return "\n".join(lines + ["| " + " | ".join(c) + " |" for c in cells])


def render_rich(headers: list[str], cells: list[list[str]], console) -> None:
    table = Table(header_style="bold", show_edge=False)
    for i, h in enumerate(headers):
        table.add_column(h, justify="right" if 2 <= i < len(headers) - 1 else "left")
    for c in cells:
        table.add_row(*c)
    console.print(table)


# ---------------------------------------------------------------------------- JSON


def _estimate_json(e: Optional[Estimate]) -> Optional[dict[str, Any]]:
    return None if e is None else {"value": e.value, "lo": e.lo, "hi": e.hi, "n": e.n}


def _reach_json(r: Reach) -> dict[str, Any]:
    return {
        "runs": r.runs,
        "reached": r.reached,
        "median": r.median,
        "first": r.first,
        "last": r.last,
    }


def row_json(row: SummaryRow) -> dict[str, Any]:
    out: dict[str, Any] = {
        "env_id": row.env_id,
        "experiment_id": row.experiment_id,
        "n": len(row.runs),
        "runs": row.runs,
        "final_returns": row.finals,
        "iqm": _estimate_json(row.iqm),
        "improvement": _estimate_json(row.improvement),
        "is_baseline": row.is_baseline,
    }
    if row.envs:
        out["envs"] = row.envs
        return out
    mean, lo, hi = row.final_band
    out["final_mean"] = {"value": mean, "lo": lo, "hi": hi}
    out["thresholds"] = [
        {
            "threshold": t.threshold,
            "steps": _reach_json(t.steps),
            "hours": _reach_json(t.hours),
            "per_run": t.per_run,
        }
        for t in row.reaches
    ]
    out["train_hours"] = row.hours
    if row.predicted_hours:
        out["predicted_hours"] = row.predicted_hours
    out["setups"] = row.setups
    return out


def summary_document(
    rows: list[SummaryRow], pooled: list[SummaryRow], settings: dict[str, Any]
) -> dict[str, Any]:
    return {
        **settings,
        "bootstrap": {
            "method": "percentile",
            "level": LEVEL,
            "resamples": BOOTSTRAP_SAMPLES,
            "seed": BOOTSTRAP_SEED,
            "stratified_by": "env",
        },
        "normalisation": {
            e: {"random_policy": RANDOM_POLICY_RETURNS[e], "solved": reward_threshold(e)}
            for e in dict.fromkeys(e for r in pooled for e in r.envs)
        },
        "configurations": [row_json(r) for r in rows],
        "pooled": [row_json(r) for r in pooled],
    }


def print_summary(
    groups,
    metric: str,
    smooth: int,
    band: str,
    baseline: Optional[str],
    thresholds: Optional[list[float]],
    output: str,
    figures: dict[str, str],
    warn: Warn,
    clock: Optional[RateClock] = None,
) -> None:
    """The table on stdout: output is 'rich', 'markdown' or 'json' (one document, nothing else).

    With a rate clock, a second table follows: each run's measured hours beside the predicted ones.
    """
    rows = summarize(groups, metric, smooth, band, baseline, thresholds)
    pooled = pooled_rows(rows, baseline, warn)
    check = (
        hours_check(
            [r for configs in groups.values() for rs in configs.values() for r in rs], clock
        )
        if clock
        else []
    )
    if output == "json":
        settings = {
            "metric": metric,
            "smooth": smooth,
            "band": band,
            "baseline": baseline,
            "thresholds": thresholds or None,
            "figures": figures,
        }
        if clock:
            settings["rates"] = {
                "file": clock.source,
                "cpu": clock.cpu,
                "threads": clock.threads,
                "measured_at": clock.measured_at,
                "hours_check": check,
            }
        print(json_text(summary_document(rows, pooled, settings), "the --json document"))
        return
    headers = summary_headers(rows, metric, band, smooth, baseline, thresholds, clock)
    cells = table_cells(rows + pooled, band, baseline, thresholds, clock)
    if output == "markdown":
        print(render_markdown(headers, cells))
        if clock:
            print("\n" + hours_check_markdown(check, clock))
        return
    console = Console() if sys.stdout.isatty() else Console(width=240)
    render_rich(headers, cells, console)
    if clock:
        console.print(hours_check_markdown(check, clock), markup=False, highlight=False)
