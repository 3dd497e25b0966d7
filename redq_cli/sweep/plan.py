"""Sweeps: grids of configurations x seeds (or a preset: the report's Table 1, the study), run locally or on Ray.

A sweep folder `runs/<sweep>/` holds `manifest.json` (the grid, every run
and its status), the run folders (named like `redq train` names them, so
they are stable across invocations) and `logs/<run>.log` (each worker's
output). Running the same sweep again skips finished runs, resumes
unfinished ones from their latest checkpoint and starts the missing ones.

Each run executes in its own process (a local worker or a Ray task) through
`session.start_run` / `session.resume_run`; a crash is recorded as `failed`
with its error and the other runs go on. Ray is imported only for
`--backend ray`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from redq_cli.algo.config import ALGORITHM_FIELDS, ConfigError, RunConfig, format_alpha, parse_alpha, resolve_config
from redq_cli.algo.config import PRESETS as ALGORITHMS
from redq_cli.algo.envs import resolve_env, short_name
from redq_cli.errors import RunError
from redq_cli.runs.records import RunStatus
from redq_cli.runs.files import check_folder_name, numbered_path, read_json, write_json_atomic
from redq_cli.runs.paths import RunPaths
from redq_cli.sweep.grid import parse_list, parse_seeds, refuse_too_many

@dataclass(frozen=True)
class PresetRun:
    """One configuration of a sweep preset: its seeds are 0..seeds-1.

    steps None: the run takes --steps or the env's default length; a number
    is this configuration's own budget (which --steps still replaces).
    """

    algo: str
    alpha: Optional[float]  # None: learned
    n: Optional[int] = None  # N, G, M: None is the algorithm's preset
    g: Optional[int] = None
    m: Optional[int] = None
    seeds: int = 1
    steps: Optional[int] = None


# Table 1 of the report, with its seed counts.
TABLE1 = (
    PresetRun("sac", 0.05, seeds=4),
    PresetRun("sac", 0.2, seeds=4),
    PresetRun("redq", 0.05, 5, 5, 2, seeds=2),
    PresetRun("redq", 0.2, 5, 5, 2, seeds=2),
    PresetRun("redq", 0.05, 10, 20, 2, seeds=1),
)
# The study of docs/sweeps-and-plots.md: Table 1 at half the report's LunarLander budget, the fastest
# configurations at 60k (REDQ N5 G5 reaches a trailing-100 return of 200 near 55k), and learned alpha.
STUDY = (
    PresetRun("sac", 0.05, seeds=4, steps=100_000),
    PresetRun("sac", 0.2, seeds=4, steps=100_000),
    PresetRun("redq", 0.05, 5, 5, 2, seeds=2, steps=100_000),
    PresetRun("redq", 0.2, 5, 5, 2, seeds=2, steps=100_000),
    PresetRun("redq", 0.05, 10, 20, 2, seeds=1, steps=60_000),
    PresetRun("droq", None, seeds=2, steps=60_000),
    PresetRun("crossq", None, seeds=2, steps=60_000),
    PresetRun("redq", None, 5, 5, 2, seeds=3, steps=100_000),
)
SWEEP_PRESETS = {"table1": TABLE1, "study": STUDY}
PRESETS = tuple(SWEEP_PRESETS)


@dataclass
class GridSpec:
    """The axes of a general sweep; None on an axis means the preset's own value."""

    algos: list[str] = field(default_factory=lambda: ["redq"])
    n_critics: list[Optional[int]] = field(default_factory=lambda: [None])
    m_subsets: list[Optional[int]] = field(default_factory=lambda: [None])
    utds: list[Optional[int]] = field(default_factory=lambda: [None])
    alphas: list[Optional[float]] = field(default_factory=lambda: [None])
    envs: list[str] = field(default_factory=lambda: ["lunar"])
    seeds: list[int] = field(default_factory=lambda: [0])

    def to_json(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["alphas"] = [format_alpha(a) for a in self.alphas]
        return data


def build_grid(algo=None, n=None, m=None, g=None, alpha=None, env=None, seeds=None) -> GridSpec:
    return GridSpec(
        algos=[a.lower() for a in parse_list(algo or "redq", "--algo", str)],
        n_critics=parse_list(n, "-N"), m_subsets=parse_list(m, "-M"), utds=parse_list(g, "-G"),
        alphas=parse_list(alpha, "--alpha", parse_alpha) if alpha else [None],
        envs=parse_list(env or "lunar", "--env", str), seeds=parse_seeds(seeds))


def _config(algo, n, m, g, alpha, env_name, seed, steps, overrides) -> RunConfig:
    spec = resolve_env(env_name, overrides.get("env_kwargs"))
    given = {k: v for k, v in overrides.items() if k != "env_kwargs"}
    try:
        return resolve_config(algo, env=env_name, env_id=spec.env_id, env_kwargs=spec.kwargs, n_critics=n,
                              m_subset=m, utd=g, alpha=alpha, seed=seed,
                              steps=steps if steps is not None else spec.default_steps, **given)
    except ConfigError as exc:
        point = f"algo={algo} N={n or '-'} M={m or '-'} G={g or '-'} alpha={format_alpha(alpha)} env={env_name}"
        raise ConfigError(f"the grid point {point} is invalid, nothing was started: {exc}") from None


def grid_configs(grid: GridSpec, steps: Optional[int], overrides: dict[str, Any]) -> list[RunConfig]:
    """Every combination, validated up front (an M > N point refuses the whole sweep)."""
    axes = (grid.algos, grid.n_critics, grid.m_subsets, grid.utds, grid.alphas, grid.envs, grid.seeds)
    refuse_too_many(math.prod(len(axis) for axis in axes), "this grid")
    configs = [_config(a, n, m, g, al, e, s, steps, overrides) for a, n, m, g, al, e, s in itertools.product(
        grid.algos, grid.n_critics, grid.m_subsets, grid.utds, grid.alphas, grid.envs, grid.seeds)]
    return _unique(configs)


def available_runs(preset: str) -> tuple[list[PresetRun], list[PresetRun]]:
    """(runs of the preset whose algorithm this version has, the others)."""
    entries = SWEEP_PRESETS[preset]
    return [e for e in entries if e.algo in ALGORITHMS], [e for e in entries if e.algo not in ALGORITHMS]


def preset_configs(preset: str, envs: list[str], steps: Optional[int], overrides: dict[str, Any]) -> list[RunConfig]:
    """Every run of a preset on every env; --steps (steps) replaces each configuration's own budget."""
    entries, _ = available_runs(preset)
    configs = [_config(e.algo, e.n, e.m, e.g, e.alpha, env, seed, steps if steps is not None else e.steps,
                       overrides)
               for env in envs for e in entries for seed in range(e.seeds)]
    return _unique(configs)


def _unique(configs: list[RunConfig]) -> list[RunConfig]:
    from redq_cli.train.session import default_run_name

    seen: dict[str, RunConfig] = {}
    for cfg in configs:
        name = default_run_name(cfg)
        if name in seen and seen[name].to_json() != cfg.to_json():
            raise ConfigError(f"two different grid points would share the run folder {name} "
                              f"(e.g. the same env id with different env kwargs); split the sweep")
        seen.setdefault(name, cfg)  # e.g. `--algo sac -N 2` names the preset twice
    return list(seen.values())


def check_envs(configs: list[RunConfig]) -> None:
    """Build and step each env once, as `redq train` does, so bad env settings fail before any run starts."""
    from redq_cli.algo.envs import check_env_runs

    done = set()
    for cfg in configs:
        key = (cfg.env_id, json.dumps(cfg.env_kwargs, sort_keys=True, default=str))
        if key not in done:
            done.add(key)
            check_env_runs(cfg.env_id, cfg.env_kwargs)


def default_sweep_name(kind: str, configs: list[RunConfig]) -> str:
    """Stable for the same grid: Table 1 by its envs; a grid by algos, envs and a hash of its runs.

    The hash leaves out the step count so `--steps` can extend an existing sweep.
    """
    envs = "+".join(dict.fromkeys(short_name(c.env_id) for c in configs))
    if kind in SWEEP_PRESETS:
        return f"{kind}-{envs}"
    algos = "+".join(dict.fromkeys(c.algo for c in configs))
    digest = hashlib.sha1(json.dumps([{k: c.to_json()[k] for k in ALGORITHM_FIELDS} for c in configs],
                                     sort_keys=True, default=str).encode()).hexdigest()[:6]
    return f"sweep-{algos}-{envs}-{digest}"


# ---------------------------------------------------------------------------- the plan

@dataclass
class PlannedRun:
    name: str
    config: RunConfig
    action: str  # start | resume | skip | restart (a folder without any checkpoint is set aside)
    done_step: int = 0


def plan_sweep(sweep_dir: Path, configs: list[RunConfig], warn=print) -> list[PlannedRun]:
    """Decide per run: skip (finished), resume (checkpoint), start (no folder) or restart (no checkpoint).

    A run folder whose records are damaged is planned as "damaged": named with
    the reason, left untouched, and the other runs go ahead.
    """
    from redq_cli.train.session import default_run_name

    plan = []
    for cfg in configs:
        name = default_run_name(cfg)
        run_dir = sweep_dir / name
        if not run_dir.exists():
            plan.append(PlannedRun(name, cfg, "start"))
            continue
        if not (run_dir / "config.json").exists():
            raise RunError(f"{run_dir} exists but is not a run folder; move it away or pick another --name")
        try:
            plan.append(_plan_existing(run_dir, name, cfg, warn))
        except (RunError, ConfigError) as exc:
            warn(f"warning: leaving damaged run {run_dir} alone: {exc}")
            plan.append(PlannedRun(name, cfg, "damaged"))
    return plan


def _plan_existing(run_dir: Path, name: str, cfg: RunConfig, warn) -> PlannedRun:
    paths = RunPaths(run_dir)
    saved = RunConfig.from_json(read_json(paths.config), source=str(paths.config)).to_json()
    diffs = [k for k in ALGORITHM_FIELDS if _norm(saved[k]) != _norm(cfg.to_json()[k])]
    if diffs:
        raise RunError(f"{run_dir} was trained with different {', '.join(diffs)} than this sweep asks for; "
                       "use another --name for a different grid")
    status = RunStatus.read_or_empty(paths.status, warn, "deciding from the checkpoints alone")
    step = int(status.get("step") or 0)
    if status.get("state") == "finished" and step >= cfg.steps:
        return PlannedRun(name, cfg, "skip", step)
    if paths.complete_checkpoints():
        return PlannedRun(name, cfg, "resume", step)
    return PlannedRun(name, cfg, "restart")


RUNNABLE = ("start", "resume", "restart")  # plan actions that start a job
PLANNED_STATUS = {"skip": "skipped", "damaged": "damaged"}  # status of the rest before the sweep runs


def _norm(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def set_aside(run_dir: Path) -> Path:
    """Move a run folder that has no checkpoint (nothing to resume) to .discarded/, never deleting it."""
    target_root = run_dir.parent / ".discarded"
    target_root.mkdir(exist_ok=True)
    target = numbered_path(target_root, f"{run_dir.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    shutil.move(str(run_dir), str(target))
    return target


# ---------------------------------------------------------------------------- the manifest

def write_manifest(sweep_dir: Path, header: dict[str, Any], rows: dict[str, dict[str, Any]]) -> None:
    write_json_atomic(sweep_dir / "manifest.json", {**header, "updated_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                                   "runs": list(rows.values())})


def manifest_rows(plan: list[PlannedRun], previous: Optional[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    rows: dict[str, dict[str, Any]] = {}
    for p in plan:
        c = p.config
        rows[p.name] = {"name": p.name, "experiment_id": c.experiment_id, "env_id": c.env_id, "seed": c.seed,
                        "steps": c.steps, "action": p.action,
                        "status": {"skip": "finished", "damaged": "damaged"}.get(p.action, "pending"),
                        "step": p.done_step,
                        "last100": None, "error": None}
    for old in (previous or {}).get("runs", []):  # runs of an earlier, different grid under the same name
        rows.setdefault(old["name"], {**old, "action": "not in this grid"})
    return rows


# ---------------------------------------------------------------------------- the command

@dataclass
class SweepRequest:
    preset: Optional[str] = None
    env: Optional[str] = None
    algo: Optional[str] = None
    n_critics: Optional[str] = None
    m_subset: Optional[str] = None
    utd: Optional[str] = None
    alpha: Optional[str] = None
    seeds: Optional[str] = None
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
    overrides: dict[str, Any] = field(default_factory=dict)  # train options passed through


def resolve_request(req: SweepRequest) -> tuple[str, dict[str, Any], list[RunConfig]]:
    """(kind, grid description, configs), every config validated before anything starts."""
    if req.steps is not None and req.steps <= 0:
        raise ConfigError(f"--steps must be positive, got {req.steps}")
    if req.preset is None:
        grid = build_grid(req.algo, req.n_critics, req.m_subset, req.utd, req.alpha, req.env, req.seeds)
        return "grid", grid.to_json(), grid_configs(grid, req.steps, req.overrides)
    preset = req.preset.lower()
    if preset not in PRESETS:
        raise ConfigError(f"unknown sweep preset {req.preset!r} (available: {', '.join(PRESETS)}); "
                          "omit it to sweep a grid given by --algo/-N/-M/-G/--alpha/--env/--seeds")
    fixed = [flag for flag, value in (("--algo", req.algo), ("-N", req.n_critics), ("-M", req.m_subset),
                                      ("-G", req.utd), ("--alpha", req.alpha), ("--seeds", req.seeds))
             if value is not None]
    if fixed:
        raise ConfigError(f"{preset} fixes its configurations and seeds; drop {', '.join(fixed)} "
                          "(or sweep a grid without the preset)")
    envs = parse_list(req.env or "lunar", "--env", str)
    entries, missing = available_runs(preset)
    if missing:
        from redq_cli.analysis.listing import warn_stderr

        warn_stderr(f"warning: {preset} leaves out {', '.join(sorted({e.algo for e in missing}))}: "
                    "not an algorithm of this version")
    table = [{"algo": e.algo, "alpha": e.alpha, "N": e.n, "G": e.g, "M": e.m, "runs": e.seeds,
              **({"steps": e.steps} if e.steps is not None else {})} for e in entries]
    return preset, {"preset": preset, "envs": envs, "table": table}, preset_configs(preset, envs, req.steps,
                                                                                    req.overrides)


def check_backend(req: SweepRequest) -> None:
    if req.backend not in ("local", "ray"):
        raise ConfigError(f"--backend must be local or ray, got {req.backend!r}")
    if req.backend == "local" and req.address:
        raise ConfigError("--address is for --backend ray")
    if req.cpus_per_run <= 0 or req.gpus_per_run < 0:
        raise ConfigError("--cpus-per-run must be > 0 and --gpus-per-run >= 0 (fractions allowed)")
    if req.backend == "ray":
        from redq_cli.sweep.backends import ray_module

        ray_module()  # missing extra: refuse before any folder exists
    if req.tensorboard:
        from redq_cli.train.tracking import require_tensorboard

        require_tensorboard()


def print_plan(sweep_dir: Path, plan: list[PlannedRun]) -> None:
    counts: dict[str, int] = {}
    for p in plan:
        counts[p.action] = counts.get(p.action, 0) + 1
    print(f"sweep {sweep_dir}: {len(plan)} runs ({', '.join(f'{n} {a}' for a, n in counts.items())})")
    for p in plan:
        c = p.config
        print(f"  {p.action:<8} {p.name}  ({c.env_id}, {c.steps} steps"
              + (f", from step {p.done_step}" if p.action == "resume" else "") + ")")


def sweep_command(req: SweepRequest) -> int:
    """Plan, then run what is not finished; exit code 0 all finished, 1 some failed, 130 interrupted."""
    from redq_cli.analysis.listing import warn_stderr
    from redq_cli.sweep.view import OverviewRow, SweepOverview
    from redq_cli.sweep.backends import available_cores, run_local, run_ray, split_cores

    kind, grid, configs = resolve_request(req)
    check_envs(configs)
    check_backend(req)
    name = check_folder_name(req.name or default_sweep_name(kind, configs))
    # Absolute: Ray workers on other nodes must find the same (shared) storage path.
    sweep_dir = (Path(req.runs_dir) / name).absolute()
    plan = plan_sweep(sweep_dir, configs, warn_stderr)
    cores = available_cores()
    if req.backend == "local":  # checked before --dry-run returns: a dry run validates what the real one does
        workers, threads = split_cores(req.workers, req.threads, sum(p.action in RUNNABLE for p in plan), cores,
                                       warn_stderr)
    else:
        workers, threads = 0, req.threads or max(1, int(req.cpus_per_run))
    if req.dry_run:
        print_plan(sweep_dir, plan)
        return 0
    sweep_dir.mkdir(parents=True, exist_ok=True)
    previous = read_json(sweep_dir / "manifest.json") if (sweep_dir / "manifest.json").exists() else None
    header = {"format": 1, "name": name, "kind": kind, "grid": grid,
              "overrides": json.loads(json.dumps(req.overrides, default=list)),
              "backend": {"kind": req.backend, "workers": workers, "threads_per_run": threads,
                          "address": req.address, "cpus_per_run": req.cpus_per_run,
                          "gpus_per_run": req.gpus_per_run},
              "created_at": (previous or {}).get("created_at") or time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    rows = manifest_rows(plan, previous)
    for p in plan:
        if p.action == "restart":
            moved = set_aside(sweep_dir / p.name)
            warn_stderr(f"{p.name} had no checkpoint to resume; moved it to {moved} and starting it again")
    write_manifest(sweep_dir, header, rows)

    jobs = [{"name": p.name, "sweep_dir": str(sweep_dir), "config": p.config.to_json(),
             "action": "resume" if p.action == "resume" else "start", "threads": threads,
             "tensorboard": req.tensorboard} for p in plan if p.action in RUNNABLE]
    overview = SweepOverview(f"sweep {name}", [
        OverviewRow(p.name, p.config.steps, status=PLANNED_STATUS.get(p.action, "pending"),
                    step=p.done_step) for p in plan])

    def handle(kind: str, run: str, *args) -> None:
        overview.event(kind, run, *args)
        row = rows[run]
        if kind == "started":
            row.update(status="running", started_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        elif kind == "done":
            result = args[0]
            row.update(status=result["status"], error=result.get("error"),
                       step=result.get("step", row["step"]), last100=result.get("last100"),
                       ended_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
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
            print(f"  damaged, left alone: {r['name']} (see the warning above; `redq ls {sweep_dir}` names the reason)")
        else:
            print(f"  failed: {r['name']}: {r['error']} (log: {sweep_dir / 'logs' / (r['name'] + '.log')})")
    if interrupted or any(r["status"] in ("interrupted", "pending") for r in current):
        print("interrupted; run the same command again to resume")
        return 130
    return 1 if failed else 0
