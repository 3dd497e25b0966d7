"""Sweeps: grids of configurations x seeds, a preset (the report's Table 1) or a plan file's parts,
run locally or on Ray.

A sweep folder `runs/<sweep>/` holds `manifest.json` (the grid, every run
and its status), the run folders (named like `redq train` names them, so
they are stable across invocations) and `logs/<run>.log` (each worker's
output). Running the same sweep again skips finished runs, resumes
unfinished ones from their latest checkpoint and starts the missing ones.

Each run executes in its own process (a local worker or a Ray task) through
`session.start_run` / `session.resume_run`; a crash is recorded as `failed`
with its error and the other runs go on. Ray is imported only for
`--backend ray`.

This module is the command: a `SweepRequest` resolved into configs
(sweep/grid.py, sweep/preset_runs.py, sweep/plan.py), planned (sweep/planning.py), then run by a
backend (sweep/backends.py) under the live overview (sweep/view.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.validation import MAX_THREADS
from redq_cli.errors import NotRegularFile, bad_runs_exit, warn_stderr
from redq_cli.formatting import now_iso
from redq_cli.runs.folders import check_folder_name, default_run_name
from redq_cli.runs.lock import run_lock
from redq_cli.runs.paths import RunPaths, check_regular_file
from redq_cli.sweep.backends import available_cores, ray_module, run_local, run_ray, split_cores
from redq_cli.sweep.estimate import Estimate, estimate_lines, estimate_sweep
from redq_cli.sweep.grid import (
    AXES,
    GridSpec,
    axis_flag,
    axis_values,
    build_grid,
    check_envs,
    default_sweep_name,
    grid_configs,
    preset_configs,
    preset_runs,
)
from redq_cli.sweep.plan import load_plan, part_configs, plan_configs, plan_sweep_name, plan_table
from redq_cli.sweep.planning import (
    PLANNED_STATUS,
    RUNNABLE,
    PlannedRun,
    manifest_rows,
    plan_sweep,
    read_manifest,
    set_aside,
    write_manifest,
)
from redq_cli.sweep.preset_runs import SWEEP_PRESET_NAMES, PresetRun, available_runs
from redq_cli.sweep.view import OverviewRow, SweepOverview
from redq_cli.train.tracking import require_tensorboard

__all__ = [
    "SweepRequest",
    "check_backend",
    "default_sweep_name",
    "plan_sweep",
    "preset_configs",
    "print_plan",
    "resolve_request",
    "sweep_command",
]


@dataclass
class SweepRequest:
    preset: Optional[str] = None
    axes: dict[str, Optional[str]] = field(
        default_factory=dict
    )  # grid axis (field name) -> its comma text
    steps: Optional[int] = None
    name: Optional[str] = None
    runs_dir: Path = Path("runs")
    backend: str = "local"
    workers: int = 0
    threads: int = 0
    address: Optional[str] = None
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0
    tensorboard: bool = False
    dry_run: bool = False
    plan: Optional[Path] = None  # a plan file (sweep/plan.py) instead of a preset or a grid
    part: Optional[str] = None  # with a plan: run this part alone
    estimate: bool = True  # --dry-run: measure (or reuse) rates and print the expected hours
    overrides: dict[str, Any] = field(default_factory=dict)  # train options passed through


def resolve_request(req: SweepRequest) -> tuple[str, dict[str, Any], list[RunConfig]]:
    """(kind, grid description, configs), every config validated before anything starts."""
    if req.steps is not None and req.steps <= 0:
        raise ConfigError(f"--steps must be positive, got {req.steps}")
    if req.part is not None and req.plan is None:
        raise ConfigError("--part is for a plan file (redq sweep --plan FILE --part NAME)")
    if req.plan is not None:
        return resolve_plan(req)
    if req.preset is None:
        grid = build_grid(req.axes)
        return "grid", grid.to_json(), grid_configs(grid, req.steps, req.overrides)
    preset = req.preset.lower()
    if preset not in SWEEP_PRESET_NAMES:
        raise ConfigError(
            f"unknown sweep preset {req.preset!r} (available: {', '.join(SWEEP_PRESET_NAMES)}); "
            f"omit it to sweep a grid given by {'/'.join(axis_flag(name) for name in AXES)}"
        )
    fixed = [axis_flag(name) for name in PresetRun.fixes() if req.axes.get(name) is not None]
    if fixed:
        raise ConfigError(
            f"{preset} fixes its configurations and seeds; drop {', '.join(fixed)} "
            "(or sweep a grid without the preset)"
        )
    envs = [
        env if env is not None else RunConfig.env for env in axis_values("env", req.axes.get("env"))
    ]
    free_axes = GridSpec(
        {
            name: axis_values(name, req.axes.get(name))
            for name in AXES
            if name not in PresetRun.fixes() and name != "env"
        }
    )
    _, missing = available_runs(preset)
    if missing:
        warn_stderr(
            f"warning: {preset} leaves out {', '.join(sorted({e.algo for e in missing}))}: "
            "not an algorithm of this version"
        )
    seeds: dict[tuple, list[int]] = {}
    for env, e, seed in preset_runs(preset, envs):
        seeds.setdefault((env, e), []).append(seed)
    table = [
        {
            "env": env,
            "algo": e.algo,
            "alpha": e.alpha,
            "N": e.n,
            "G": e.g,
            "M": e.m,
            "seeds": chosen,
            **({"steps": e.steps} if e.steps is not None else {}),
            **({"critic_hidden": list(e.critic_hidden)} if e.critic_hidden is not None else {}),
            **({"kernels": e.kernels} if e.kernels is not None else {}),
        }
        for (env, e), chosen in seeds.items()
    ]
    description = {
        "preset": preset,
        "envs": envs,
        "table": table,
        **free_axes.to_json(),
    }
    return preset, description, preset_configs(preset, envs, req.steps, req.overrides, free_axes)


def resolve_plan(req: SweepRequest) -> tuple[str, dict[str, Any], list[RunConfig]]:
    """A plan file's runs (or one part's): the plan fixes every run, so no preset or grid axis."""
    if req.preset is not None:
        raise ConfigError(f"--plan gives the runs; drop the preset {req.preset!r}")
    given = [axis_flag(name) for name in AXES if req.axes.get(name) is not None]
    if given:
        raise ConfigError(
            f"--plan fixes every run's configuration and seeds; drop {', '.join(given)} "
            "(or give the runs in the plan)"
        )
    plan = load_plan(req.plan)
    description = {
        "plan": str(req.plan),
        **({"part": req.part} if req.part else {}),
        "table": plan_table(plan, req.part),
    }
    return "plan", description, plan_configs(plan, req.steps, req.overrides, req.part)


def part_labels(req: SweepRequest) -> dict[str, str]:
    """Run name -> the part of the request's plan it is first in ({} without a plan)."""
    if req.plan is None:
        return {}
    labels: dict[str, str] = {}
    for part, cfg in part_configs(load_plan(req.plan), req.steps, req.overrides):
        labels.setdefault(default_run_name(cfg), part)
    return labels


def sweep_name(req: SweepRequest, kind: str, configs: list[RunConfig]) -> str:
    """--name, else the plan's name, else the preset's or the grid's default name."""
    if req.name:
        return req.name
    if req.plan is not None:
        return plan_sweep_name(load_plan(req.plan), configs)
    return default_sweep_name(kind, configs)


def check_backend(req: SweepRequest) -> None:
    if req.backend not in ("local", "ray"):
        raise ConfigError(f"--backend must be local or ray, got {req.backend!r}")
    if req.backend == "local" and req.address:
        raise ConfigError("--address is for --backend ray")
    if req.threads > MAX_THREADS:  # torch.set_num_threads would kill each worker
        raise ConfigError(
            f"--threads must be in 0..{MAX_THREADS} (0: automatic), got {req.threads}"
        )
    if req.cpus_per_run <= 0 or req.gpus_per_run < 0:
        raise ConfigError("--cpus-per-run must be > 0 and --gpus-per-run >= 0 (fractions allowed)")
    if req.backend == "ray":
        ray_module()  # missing extra: refuse before any folder exists
    if req.tensorboard:
        require_tensorboard()


def print_plan(
    sweep_dir: Path,
    plan: list[PlannedRun],
    estimate: Optional[Estimate] = None,
    parts: Optional[dict[str, str]] = None,
) -> None:
    counts: dict[str, int] = {}
    for p in plan:
        counts[p.action] = counts.get(p.action, 0) + 1
    print(
        f"sweep {sweep_dir}: {len(plan)} runs ({', '.join(f'{n} {a}' for a, n in counts.items())})"
    )
    for p in plan:
        c = p.config
        part = (parts or {}).get(p.name)
        expected = estimate.runs.get(p.name) if estimate is not None else None
        print(
            f"  {p.action:<8} {p.name}  ({c.env_id}, {c.steps} steps"
            + (f", from step {p.done_step}" if p.action == "resume" else "")
            + ")"
            + (f"  part {part}" if part else "")
            + (f"  ~{expected.hours:.2f} h at {expected.rate:.1f} steps/s" if expected else "")
        )
    if estimate is not None:
        print("\n".join(estimate_lines(estimate)))


def sweep_command(req: SweepRequest) -> int:
    """Plan, then run what is not finished; exit code 0 all finished, 1 some failed, 130
    interrupted."""
    kind, grid, configs = resolve_request(req)
    check_envs(configs)
    check_backend(req)
    name = check_folder_name(sweep_name(req, kind, configs))
    # Absolute: Ray workers on other nodes must find the same (shared) storage path.
    sweep_dir = (Path(req.runs_dir) / name).absolute()
    if req.dry_run:
        plan = plan_sweep(sweep_dir, configs, warn_stderr)
        workers, threads = worker_split(req, plan)  # a dry run validates what the real one does
        estimate = (
            estimate_sweep(
                sweep_dir, plan, workers or 1, threads or 1, available_cores(), say=warn_stderr
            )
            if req.estimate and any(p.action in RUNNABLE for p in plan)
            else None
        )
        print_plan(sweep_dir, plan, estimate, part_labels(req))
        # The real sweep would leave each damaged run alone and exit 1: so does its dry run.
        return bad_runs_exit(
            [p.name for p in plan if p.action == "damaged"], len(plan), "damaged, left alone"
        )
    sweep_dir.mkdir(parents=True, exist_ok=True)
    # One sweep per folder at a time: a second identical sweep would plan the same runs and start
    # them twice (duplicate folders `plot` would count as seeds); it is refused with the holder's
    # pid.
    with run_lock(sweep_dir, warn=warn_stderr, doing="run as a sweep"):
        return _run_sweep(req, name, kind, grid, sweep_dir, configs)


def check_output_paths(sweep_dir: Path, names: list[str], tensorboard: bool) -> None:
    """Check, then change: logs/ and the log file of every run about to start (and, with
    --tensorboard, the tensorboard/ folder of each run resumed) are inside their folder and of their
    kind or absent, else one RunError (exit 2) before anything is moved, written or started. The
    workers open them through the same rule again (backends.py, train/tracking.py), where a change
    since is refused."""
    RunPaths(sweep_dir).folder("logs")
    for name in names:
        check_regular_file(RunPaths(sweep_dir).file("logs", f"{name}.log"))
        board = RunPaths(sweep_dir / name).file("tensorboard") if tensorboard else None
        if board is not None and board.exists() and not board.is_dir():
            raise NotRegularFile(f"{board} is not a folder")


def worker_split(req: SweepRequest, plan: list[PlannedRun]) -> tuple[int, int]:
    """(workers, threads per run) of the backend for this plan."""
    if req.backend == "local":
        return split_cores(
            req.workers,
            req.threads,
            sum(p.action in RUNNABLE for p in plan),
            available_cores(),
            warn_stderr,
        )
    return 0, req.threads or max(1, int(req.cpus_per_run))


def _run_sweep(
    req: SweepRequest,
    name: str,
    kind: str,
    grid: dict[str, Any],
    sweep_dir: Path,
    configs: list[RunConfig],
) -> int:
    """Plan and run the sweep (the caller holds the sweep folder's lock)."""
    plan = plan_sweep(sweep_dir, configs, warn_stderr)
    workers, threads = worker_split(req, plan)
    check_output_paths(sweep_dir, [p.name for p in plan if p.action in RUNNABLE], req.tensorboard)
    previous = read_manifest(sweep_dir)
    header = {
        "format": 1,
        "name": name,
        "kind": kind,
        "grid": grid,
        "overrides": json.loads(json.dumps(req.overrides, default=list)),
        "backend": {
            "kind": req.backend,
            "workers": workers,
            "threads_per_run": threads,
            "address": req.address,
            "cpus_per_run": req.cpus_per_run,
            "gpus_per_run": req.gpus_per_run,
        },
        "created_at": (previous or {}).get("created_at") or now_iso(),
    }
    rows = manifest_rows(plan, previous)
    for p in plan:
        if p.action == "restart":
            moved = set_aside(sweep_dir / p.name)
            warn_stderr(
                f"{p.name} had no checkpoint to resume; moved it to {moved} and starting it again"
            )
    write_manifest(sweep_dir, header, rows)

    jobs = [
        {
            "name": p.name,
            "sweep_dir": str(sweep_dir),
            "config": p.config.to_json(),
            "action": "resume" if p.action == "resume" else "start",
            "threads": threads,
            "tensorboard": req.tensorboard,
        }
        for p in plan
        if p.action in RUNNABLE
    ]
    overview = SweepOverview(
        f"sweep {name}",
        [
            OverviewRow(
                p.name,
                p.config.steps,
                status=PLANNED_STATUS.get(p.action, "pending"),
                step=p.done_step,
            )
            for p in plan
        ],
    )

    def handle(kind: str, run: str, *args) -> None:
        overview.event(kind, run, *args)
        row = rows[run]
        if kind == "started":
            row.update(status="running", started_at=now_iso())
        elif kind == "done":
            result = args[0]
            row.update(
                status=result["status"],
                error=result.get("error"),
                step=result.get("step", row["step"]),
                last100=result.get("last100"),
                ended_at=now_iso(),
            )
        else:
            return
        write_manifest(sweep_dir, header, rows)

    interrupted = False
    with overview:
        try:
            if not jobs:
                pass  # everything finished already: no workers, no cluster connection
            elif req.backend == "local":
                run_local(jobs, workers, handle)
            else:
                run_ray(jobs, req.address, req.cpus_per_run, req.gpus_per_run, handle)
        except KeyboardInterrupt:
            interrupted = True
    for row in rows.values():
        if row["status"] in ("pending", "running") and row["action"] != "not in this grid":
            row["status"] = "interrupted" if row["status"] == "running" else "pending"
    write_manifest(sweep_dir, header, rows)
    current = [rows[p.name] for p in plan]
    failed = [r for r in current if r["status"] in ("failed", "damaged")]
    print(f"sweep {sweep_dir}: {overview.summary()}; manifest {sweep_dir / 'manifest.json'}")
    for r in failed:
        if r["status"] == "damaged":
            print(
                f"  damaged, left alone: {r['name']} "
                f"(see the warning above; `redq ls {sweep_dir}` names the reason)"
            )
        else:
            print(
                f"  failed: {r['name']}: {r['error']} "
                f"(log: {sweep_dir / 'logs' / (r['name'] + '.log')})"
            )
    if interrupted or any(r["status"] in ("interrupted", "pending") for r in current):
        print("interrupted; run the same command again to resume")
        return 130
    return bad_runs_exit([r["name"] for r in failed], len(current), "failed or damaged")
