"""The `redq` command line: parse, validate, call one function per command. No maths here.

Exit codes: 0 done; 2 bad usage or input (one line, no traceback); 1 failure at
run time (readable message, traceback with --debug); 130 interrupted after
saving a checkpoint.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, List, Optional

import typer

try:  # typer >= 0.20 vendors click
    from typer._click import exceptions as click_exceptions
except ImportError:  # older typer depends on click
    from click import exceptions as click_exceptions

from redq_cli.algo.config import ConfigError, parse_env_kwargs, parse_widths
from redq_cli.errors import RunError

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  pretty_exceptions_enable=False,
                  help="Train, resume, evaluate and render REDQ / SAC / DroQ / CrossQ agents on Gymnasium Box2D tasks.")

EXIT_USAGE, EXIT_FAILURE, EXIT_INTERRUPTED = 2, 1, 130
STATE = {"debug": False}


def _print_version(value: bool) -> None:
    """--version: the installed package's version, read from its metadata (no torch import)."""
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            typer.echo(f"redq-cli {version('redq-cli')}")
        except PackageNotFoundError:
            from redq_cli import __version__

            typer.echo(f"redq-cli {__version__} (not installed)")
        raise typer.Exit(0)


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="Show tracebacks for run-time failures. [default: off]"),
          version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                       help="Print the package version and exit. [default: off]")):
    STATE["debug"] = debug


# The ensemble-shape options `train` and `bench` share ...
AlgoOption = Annotated[str, typer.Option("--algo", help="Preset: sac (N=M=2,G=1), redq (N=10,M=2,G=20), droq (N=M=2,G=20, dropout+LayerNorm), crossq (N=M=2,G=1, batch renorm, no target networks, policy delay 3). [default: redq]")]
NCriticsOption = Annotated[Optional[int], typer.Option("-N", "--n-critics", help="Number of critics N. [default: from --algo]")]
MSubsetOption = Annotated[Optional[int], typer.Option("-M", "--m-subset", help="Target-subset size M (M <= N). [default: from --algo]")]
UtdOption = Annotated[Optional[int], typer.Option("-G", "--utd", help="Critic updates per env step G. [default: from --algo]")]
# ... the network widths they share ...
HiddenOption = Annotated[Optional[str], typer.Option("--hidden", help="Hidden layer widths of policy and critics alike, e.g. 256,256. [default: 256,256; crossq: see --policy-hidden, --critic-hidden]")]
PolicyHiddenOption = Annotated[Optional[str], typer.Option("--policy-hidden", help="Policy hidden widths (overrides --hidden for the policy). [default: 256,256]")]
CriticHiddenOption = Annotated[Optional[str], typer.Option("--critic-hidden", help="Critic hidden widths (overrides --hidden for the critics). [default: 256,256; crossq 1024,1024 (the paper: 2048,2048)]")]
# ... and the compute options they share.
PrecisionOption = Annotated[str, typer.Option("--precision", help="fp32 or bf16 (hidden-layer matmuls in bf16; fp32 weights, output layers, targets and losses). [default: fp32]")]
CompileOption = Annotated[bool, typer.Option("--compile/--no-compile", help="torch.compile the update. [default: off]")]
ThreadsOption = Annotated[int, typer.Option("--threads", help="torch CPU threads (0: torch's default). [default: 0]")]
# The options of commands that play a saved policy (eval, render, watch).
RunArgument = Annotated[Optional[Path], typer.Argument(help="Run folder. [default: the most recently updated run under --runs-dir]")]
CheckpointOption = Annotated[str, typer.Option("--checkpoint", help="latest, best or a step number. [default: latest]")]
EpisodeSeedOption = Annotated[Optional[int], typer.Option("--seed", help="Episode seeds as in eval. [default: the run's seed]")]
StochasticOption = Annotated[bool, typer.Option("--stochastic", help="Sample actions instead of tanh(mean). [default: off]")]
MaxStepsOption = Annotated[Optional[int], typer.Option("--max-steps", help="Cut episodes after this many steps. [default: the env's time limit]")]
LatestRunsDirOption = Annotated[Path, typer.Option("--runs-dir", help="Where to look for the latest run when RUN is omitted. [default: runs]")]


def _load_config_file(ctx: typer.Context, param: typer.CallbackParam, value: Optional[Path]) -> Optional[Path]:
    """--config (eager): the file's options become the command's defaults, so flags on the command line win."""
    if value is not None:
        from redq_cli.cli.options_file import read_options

        try:
            options = read_options(value, ctx.command)
        except ConfigError as exc:
            raise click_exceptions.BadParameter(str(exc), ctx=ctx, param=param) from None
        ctx.default_map = {**(ctx.default_map or {}), **options}
    return value


@app.command()
def train(
    ctx: typer.Context,
    env: str = typer.Argument("lunar", help="Env alias (lunar, bipedal, walker) or a Gymnasium id with Box actions. [default: lunar]"),
    algo: AlgoOption = "redq",
    n_critics: NCriticsOption = None,
    m_subset: MSubsetOption = None,
    utd: UtdOption = None,
    alpha: str = typer.Option("auto", "--alpha", help="Entropy temperature: a positive number (fixed, as in the report) or 'auto' (learned, target entropy -|A|). [default: auto]"),
    steps: Optional[int] = typer.Option(None, "--steps", help="Total environment steps. [default: 200000 lunar, 500000 bipedal, 100000 other]"),
    seed: int = typer.Option(0, "--seed", help="Seeds torch, numpy, env resets and random actions. [default: 0]"),
    start_steps: int = typer.Option(5000, "--start-steps", help="Uniform random actions before the first update. [default: 5000]"),
    batch_size: int = typer.Option(256, "--batch-size", help="Minibatch size. [default: 256]"),
    hidden: HiddenOption = None,
    policy_hidden: PolicyHiddenOption = None,
    critic_hidden: CriticHiddenOption = None,
    lr: Optional[float] = typer.Option(None, "--lr", help="Adam learning rate for policy, critics and alpha. [default: 3e-4; crossq 1e-3]"),
    policy_delay: Optional[int] = typer.Option(None, "--policy-delay", help="crossq: critic steps per policy and alpha step. [default: 3]"),
    renorm_warmup: Optional[int] = typer.Option(None, "--renorm-warmup", help="crossq: training-mode calls of each batch-renorm layer with plain batch statistics before renormalizing. [default: 100000]"),
    gamma: float = typer.Option(0.99, "--gamma", help="Discount factor. [default: 0.99]"),
    tau: float = typer.Option(0.005, "--tau", help="Polyak rate: target <- (1-tau) target + tau online (rho = 1 - tau). [default: 0.005]"),
    buffer_size: int = typer.Option(1_000_000, "--buffer-size", help="Replay buffer capacity (transitions). [default: 1000000]"),
    eval_every: int = typer.Option(5000, "--eval-every", help="Deterministic evaluation every K steps (0: never). [default: 5000]"),
    eval_episodes: int = typer.Option(5, "--eval-episodes", help="Episodes per evaluation. [default: 5]"),
    save_every: int = typer.Option(10_000, "--save-every", help="Checkpoint every K steps (0: only at the end). [default: 10000]"),
    keep: int = typer.Option(3, "--keep", help="Checkpoints kept (latest and best are never removed). [default: 3]"),
    milestone_every: int = typer.Option(0, "--milestone-every", help="Also checkpoint at every multiple of K steps and keep those for good, beyond --keep (for `render --checkpoints`; 0: none). [default: 0]"),
    video_every: int = typer.Option(0, "--video-every", help="Record an evaluation episode mp4 every K steps (0: never). [default: 0]"),
    env_kwarg: List[str] = typer.Option([], "--env-kwarg", help="Extra env constructor argument key=value (repeatable). [default: none]"),
    name: Optional[str] = typer.Option(None, "--name", help="Run folder name. [default: <expid>-<Env>-s<seed>]"),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where run folders go. [default: runs]"),
    device: str = typer.Option("auto", "--device", help="auto (CUDA if present), cpu or cuda. [default: auto]"),
    threads: ThreadsOption = 0,
    precision: PrecisionOption = "fp32",
    compile: CompileOption = False,
    quiet: bool = typer.Option(False, "--quiet", help="Print only the run folder and a final summary. [default: off]"),
    tensorboard: bool = typer.Option(False, "--tensorboard", help="Also write TensorBoard scalars to <run>/tensorboard/ (needs the [tensorboard] extra). [default: off]"),
    config: Optional[Path] = typer.Option(None, "--config", is_eager=True, callback=_load_config_file, help="TOML file of train options under their long flag names (n-critics = 5); flags given on the command line win. [default: none]"),
    print_config: bool = typer.Option(False, "--print-config", help="Print the resolved options as a TOML file for --config and exit without training. [default: off]"),
):
    """Train an agent; writes runs/<expid>-<Env>-s<seed>/."""
    from redq_cli.api import train_config
    from redq_cli.runs.files import check_folder_name, runs_dir_problem

    def build():
        if name is not None:
            check_folder_name(name)
        problem = runs_dir_problem(runs_dir)
        if problem:
            raise ConfigError(problem)
        # Bad env kwargs and action spaces fail here, before anything is built; the device, networks and
        # buffer are built by start_run before it creates the run folder.
        return train_config(
            env, algo, env_kwargs=parse_env_kwargs(env_kwarg), n_critics=n_critics, m_subset=m_subset,
            utd=utd, alpha=alpha, steps=steps,
            seed=seed, start_steps=start_steps, batch_size=batch_size, hidden=hidden,
            policy_hidden=policy_hidden, critic_hidden=critic_hidden,
            lr=lr, policy_delay=policy_delay, renorm_warmup=renorm_warmup, gamma=gamma, tau=tau, buffer_size=buffer_size, eval_every=eval_every, eval_episodes=eval_episodes,
            save_every=save_every, keep=keep, video_every=video_every, device=device, threads=threads,
            precision=precision, compile=compile, milestone_every=milestone_every)

    cfg = _guard(build)
    if print_config:
        from redq_cli.cli.options_file import dump_train_options

        typer.echo(dump_train_options(cfg, env_kwarg), nl=False)
        raise typer.Exit(0)
    from redq_cli.train.session import start_run  # torch: only once the options are known to be good
    listener = _guard(_tensorboard_listener) if tensorboard else None
    result = _guard(lambda: start_run(cfg, runs_dir, name, quiet=quiet, extra_events=listener))
    raise typer.Exit(EXIT_INTERRUPTED if result.interrupted else 0)


@app.command()
def resume(
    run: Path = typer.Argument(..., help="Run folder to continue in place."),
    steps: Optional[int] = typer.Option(None, "--steps", help="New total steps (extends a finished run). [default: as saved]"),
    device: Optional[str] = typer.Option(None, "--device", help="auto, cpu or cuda. [default: as saved]"),
    threads: Optional[int] = typer.Option(None, "--threads", help="torch CPU threads. [default: as saved]"),
    eval_every: Optional[int] = typer.Option(None, "--eval-every", help="Evaluation cadence. [default: as saved]"),
    save_every: Optional[int] = typer.Option(None, "--save-every", help="Checkpoint cadence. [default: as saved]"),
    keep: Optional[int] = typer.Option(None, "--keep", help="Checkpoints kept. [default: as saved]"),
    milestone_every: Optional[int] = typer.Option(None, "--milestone-every", help="Milestone checkpoint cadence (kept beyond --keep; 0: none). [default: as saved]"),
    video_every: Optional[int] = typer.Option(None, "--video-every", help="Video cadence. [default: as saved]"),
    quiet: bool = typer.Option(False, "--quiet", help="Print only the run folder and a final summary. [default: off]"),
):
    """Continue a run exactly where its latest checkpoint left it, in the same folder."""
    from redq_cli.train.session import resume_run

    overrides = dict(steps=steps, device=device, threads=threads, eval_every=eval_every,
                     save_every=save_every, keep=keep, video_every=video_every, milestone_every=milestone_every)
    result = _guard(lambda: resume_run(run, overrides, quiet=quiet))
    raise typer.Exit(EXIT_INTERRUPTED if result.interrupted else 0)


@app.command("eval")
def eval_command(
    run: Optional[Path] = typer.Argument(None, help="Run folder. [default: the most recently updated run under --runs-dir]"),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="latest, best or a step number. [default: latest]"),
    episodes: int = typer.Option(20, "--episodes", help="Evaluation episodes. [default: 20]"),
    seed: Optional[int] = typer.Option(None, "--seed", help="Episode i resets with seed 10000000 + 1000*SEED + i (as training evaluations do). [default: the run's seed]"),
    stochastic: bool = typer.Option(False, "--stochastic", help="Sample actions from the policy instead of tanh(mean). [default: off]"),
    bias: bool = typer.Option(False, "--bias", help="Also report the critics' normalised Q bias against soft Monte Carlo returns (see docs). [default: off]"),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Cut episodes after this many steps. [default: the env's time limit]"),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where to look for the latest run when RUN is omitted. [default: runs]"),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON document (per-episode returns, lengths, summary) on stdout. [default: off]"),
):
    """Score a run's saved policy; results are also appended to RUN/eval_results.jsonl."""
    from redq_cli.analysis.evaluation import evaluate_command

    _guard(lambda: evaluate_command(run, runs_dir, checkpoint, episodes, seed, stochastic, bias, max_steps, json_out))


@app.command()
def render(
    runs: Optional[List[Path]] = typer.Argument(None, metavar="RUN", help="Run folder (several with --grid). [default: the most recently updated run under --runs-dir]"),
    grid: bool = typer.Option(False, "--grid", help="One mp4 of the RUNs side by side (to the first RUN's videos/), every tile captioned with experiment id, step and return so far, all reset with the same episode seed; a tile whose episode has ended holds its last frame. [default: off]"),
    checkpoints: Optional[str] = typer.Option(None, "--checkpoints", help="Learning-progress reel of one RUN: comma list of checkpoint steps, best, latest (e.g. 20000,60000,best), one episode each with the same seed, played in that order. [default: none]"),
    frames: bool = typer.Option(False, "--frames", help="Write a captioned PNG frame strip (to RUN/frames/) instead of the mp4. [default: off]"),
    video: Optional[bool] = typer.Option(None, "--video/--no-video", help="Write the mp4 (to RUN/videos/). [default: on, off with --frames]"),
    strip_frames: int = typer.Option(8, "--strip-frames", help="Frames in a strip, evenly spaced over the episode. [default: 8]"),
    strip_cols: int = typer.Option(0, "--strip-cols", help="Strip columns (frames wrap into rows); 0 puts all in one row. [default: 0]"),
    frame_scale: Optional[float] = typer.Option(None, "--frame-scale", help="Scale of each frame in the strip, or of each tile with --grid/--checkpoints. [default: 0.5 in strips, 1 in tiles]"),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder, or one .mp4/.png file for a single output. [default: RUN/videos, RUN/frames]"),
    episodes: int = typer.Option(1, "--episodes", help="Episodes to render (ep0, ep1, ...). [default: 1]"),
    checkpoint: str = typer.Option("latest", "--checkpoint", help="latest, best or a step number. [default: latest]"),
    seed: Optional[int] = typer.Option(None, "--seed", help="Episode seeds as in eval. [default: the run's seed; with --grid the first RUN's]"),
    stochastic: bool = typer.Option(False, "--stochastic", help="Sample actions instead of tanh(mean). [default: off]"),
    fps: Optional[float] = typer.Option(None, "--fps", help="Video frame rate. [default: the env's, 50 for Box2D]"),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", help="Cut episodes after this many steps. [default: the env's time limit]"),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where to look for the latest run when RUN is omitted. [default: runs]"),
):
    """Render episodes off-screen to an H.264 mp4 and/or a captioned PNG frame strip; --grid compares runs,
    --checkpoints shows one run's progress."""
    from redq_cli.analysis.render import RenderOptions, render_command

    opts = RenderOptions(checkpoint=checkpoint, episodes=episodes, seed=seed, stochastic=stochastic, fps=fps,
                         video=(not frames) if video is None else video, strip=frames, strip_frames=strip_frames,
                         strip_cols=strip_cols, frame_scale=0.5 if frame_scale is None else frame_scale,
                         tile_scale=1.0 if frame_scale is None else frame_scale, out=out, max_steps=max_steps)
    runs = runs or []
    if grid or checkpoints is not None or len(runs) > 1:
        from redq_cli.analysis.montage import render_montage_command

        _guard(lambda: render_montage_command(runs, runs_dir, grid, checkpoints, opts))
        return
    _guard(lambda: render_command(runs[0] if runs else None, runs_dir, opts))


@app.command()
def watch(
    run: RunArgument = None,
    checkpoint: CheckpointOption = "latest",
    episodes: int = typer.Option(3, "--episodes", help="Episodes to play. [default: 3]"),
    seed: EpisodeSeedOption = None,
    stochastic: StochasticOption = False,
    max_steps: MaxStepsOption = None,
    runs_dir: LatestRunsDirOption = Path("runs"),
):
    """Play a run's saved policy in a window (needs a display; without one, use `redq render`)."""
    from redq_cli.analysis.watch import watch_command

    _guard(lambda: watch_command(run, runs_dir, checkpoint, episodes, seed, stochastic, max_steps))


def _tensorboard_listener():
    from redq_cli.train.tracking import TensorBoardEvents, require_tensorboard

    require_tensorboard()
    return TensorBoardEvents()


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def sweep(
    ctx: typer.Context,
    preset: Optional[str] = typer.Argument(None, help="'table1': the report's Table 1 (5 configurations, 13 runs per env); 'study': Table 1 plus DroQ, CrossQ and REDQ with learned alpha, each with its own seeds and budget (20 runs, see docs/sweeps-and-plots.md). Omit to sweep the grid of the options below. [default: none]"),
    env: Optional[str] = typer.Option(None, "--env", help="Comma list of envs, e.g. lunar,bipedal. [default: lunar]"),
    algo: Optional[str] = typer.Option(None, "--algo", help="Comma list of presets (sac, redq, droq, crossq). [default: redq]"),
    n_critics: Optional[str] = typer.Option(None, "-N", "--n-critics", help="Comma list of N. [default: from --algo]"),
    m_subset: Optional[str] = typer.Option(None, "-M", "--m-subset", help="Comma list of M (a point with M > N refuses the sweep). [default: from --algo]"),
    utd: Optional[str] = typer.Option(None, "-G", "--utd", help="Comma list of G. [default: from --algo]"),
    alpha: Optional[str] = typer.Option(None, "--alpha", help="Comma list of alphas, numbers or auto. [default: auto]"),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="Seeds: a range 0-3, a list 0,5,9 or both 0-2,7. [default: 0]"),
    steps: Optional[int] = typer.Option(None, "--steps", help="Total steps of every run, replacing a preset's own budgets (a larger value extends a finished sweep). [default: the study's budgets; else 200000 lunar, 500000 bipedal]"),
    name: Optional[str] = typer.Option(None, "--name", help="Sweep folder name under --runs-dir. [default: <preset>-<envs> or sweep-<algos>-<envs>-<hash of the grid>]"),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Where the sweep folder goes (with Ray: a path every node can reach). [default: runs]"),
    backend: str = typer.Option("local", "--backend", help="local (process pool on this machine) or ray (tasks on a Ray cluster). [default: local]"),
    workers: int = typer.Option(0, "--workers", help="Local backend: runs at once (0: one per core, at most the number of runs). [default: 0]"),
    threads: int = typer.Option(0, "--threads", help="torch threads per run (0: cores // workers locally, cpus-per-run with Ray). [default: 0]"),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster address host:port or auto. [default: Ray's lookup: RAY_ADDRESS, a local cluster, else a new local instance]"),
    cpus_per_run: float = typer.Option(1.0, "--cpus-per-run", help="Ray: CPUs reserved per run (fractions allowed). [default: 1]"),
    gpus_per_run: float = typer.Option(0.0, "--gpus-per-run", help="Ray: GPUs reserved per run (fractions allowed, e.g. 0.25). [default: 0]"),
    tensorboard: bool = typer.Option(False, "--tensorboard", help="Each run also writes TensorBoard scalars. [default: off]"),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the runs it would start, resume or skip, and stop. [default: off]"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML file of `redq train` options (as for `redq train --config`) fixed for every run; options on the command line win. [default: none]"),
):
    """Run a grid of configurations x seeds (or Table 1) into runs/<sweep>/, skipping finished runs and
    resuming unfinished ones. Any other `redq train` option (e.g. --start-steps, --hidden, --eval-every)
    passes through to every run."""
    from redq_cli.sweep.plan import SweepRequest, sweep_command
    from redq_cli.sweep.grid import apply_config_file, parse_passthrough

    train_command = ctx.parent.command.get_command(ctx.parent, "train")
    options = dict(env=env, algo=algo, n_critics=n_critics, m_subset=m_subset, utd=utd, alpha=alpha, seeds=seeds,
                   steps=steps, threads=threads, tensorboard=tensorboard)
    run_defaults: dict = {}
    if config is not None:
        options, run_defaults = _guard(lambda: apply_config_file(ctx, config, train_command, options))
    preset, overrides = _guard(lambda: parse_passthrough(train_command, preset, ctx.args, run_defaults))
    req = SweepRequest(preset=preset, **options, name=name, runs_dir=runs_dir, backend=backend, workers=workers,
                       address=address, cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run, dry_run=dry_run,
                       overrides=overrides)
    raise typer.Exit(_guard(lambda: sweep_command(req)))


@app.command()
def plot(
    runs: List[Path] = typer.Argument(..., help="Run folders and/or sweep folders (searched recursively)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Learning-curve figure (.png, .svg or .pdf); beside it go <name>-hours<ext> (the curves against training hours, with --x steps) and <name>-time<ext> (training time per configuration). [default: <first folder>/curves.png]"),
    metric: str = typer.Option("train", "--metric", help="train (episodes.csv, smoothed) or eval (evals.csv). [default: train]"),
    x: str = typer.Option("steps", "--x", help="steps (environment steps) or time (training hours). [default: steps]"),
    band: str = typer.Option("ci", "--band", help="ci (95% bootstrap CI of the mean over seeds) or std (±1 std). [default: ci]"),
    smooth: Optional[int] = typer.Option(None, "--smooth", help="Episodes in the trailing mean. [default: 100 for train, 1 for eval]"),
    env: Optional[str] = typer.Option(None, "--env", help="Only runs of this env (alias or id). [default: all, one panel per env]"),
    points: int = typer.Option(200, "--points", help="Points of the common step grid. [default: 200]"),
    markdown: bool = typer.Option(False, "--markdown", help="Print the summary table as Markdown. [default: rich table]"),
    baseline: Optional[str] = typer.Option(None, "--baseline", help="Configuration (experiment id) the probability of improvement compares with. [default: SAC_alpha0.2 when plotted, else none]"),
    threshold: List[float] = typer.Option([], "--threshold", help="Return whose first crossing (steps and hours) the table shows; repeatable. [default: the env's solve threshold, 200 lunar, 300 bipedal]"),
    json_out: bool = typer.Option(False, "--json", help="Print the summary's numbers as one JSON document on stdout. [default: off]"),
):
    """Figure 3 (learning curves, band across seeds), the same against training hours, Figure 4 (training
    hours, ratio to SAC) and a summary table (IQM, probability of improvement, steps and hours to a threshold)."""
    from redq_cli.analysis.plots import plot_command

    raise typer.Exit(_guard(lambda: plot_command(runs, out, metric=metric, x_axis=x, band=band, smooth=smooth,
                                                 markdown=markdown, env=env, points=points, baseline=baseline,
                                                 thresholds=list(threshold), json_out=json_out)))


@app.command("ls")
def ls_command(
    runs_dir: Path = typer.Argument(Path("runs"), help="Folder of runs (sweeps included) or one run folder. [default: runs]"),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON list of runs on stdout. [default: off]"),
):
    """List runs: env, experiment id, seed, steps, last-100 return, best eval, status, wall time."""
    from redq_cli.analysis.listing import ls_command as list_runs

    raise typer.Exit(_guard(lambda: list_runs(runs_dir, json_out)))


@app.command()
def bench(
    env: str = typer.Argument("bipedal", help="Env alias or Gymnasium id (only its dimensions and steps matter). [default: bipedal]"),
    algo: AlgoOption = "redq",
    n_critics: NCriticsOption = None,
    m_subset: MSubsetOption = None,
    utd: UtdOption = None,
    steps: int = typer.Option(20, "--steps", help="Timed environment steps (each does G critic updates). [default: 20]"),
    warmup: int = typer.Option(3, "--warmup", help="Untimed steps first (torch.compile happens here). [default: 3]"),
    precision: PrecisionOption = "fp32",
    compile: CompileOption = False,
    device: str = typer.Option("cpu", "--device", help="cpu, cuda or auto. [default: cpu]"),
    threads: ThreadsOption = 0,
    batch_size: int = typer.Option(256, "--batch-size", help="Minibatch size. [default: 256]"),
    hidden: HiddenOption = None,
    policy_hidden: PolicyHiddenOption = None,
    critic_hidden: CriticHiddenOption = None,
    rss_1m: bool = typer.Option(True, "--rss-1m/--no-rss-1m", help="Also report the peak RSS of a 1M-transition buffer (child process, a few seconds). [default: on]"),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout. [default: off]"),
):
    """Time the training phase (act, env step, G critic updates, policy update) on a pre-filled buffer."""
    from redq_cli.train.bench import BenchOptions, bench_command

    def build():
        return BenchOptions(env=env, algo=algo.lower(), n_critics=n_critics, m_subset=m_subset, utd=utd, steps=steps,
                            warmup=warmup, precision=precision, compile=compile, device=device, threads=threads,
                            batch_size=batch_size, hidden=parse_widths(hidden, "--hidden"),
                            policy_hidden=parse_widths(policy_hidden, "--policy-hidden"),
                            critic_hidden=parse_widths(critic_hidden, "--critic-hidden"), rss_1m=rss_1m)

    opts = _guard(build)
    raise typer.Exit(_guard(lambda: bench_command(opts, json_out)))


# ---------------------------------------------------------------------------- error handling

def _guard(fn):
    """Run fn; bad input -> one line + exit 2; run-time failure -> message + exit 1."""
    try:
        return fn()
    except (ConfigError, RunError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_USAGE)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    except typer.Exit:
        raise
    except Exception as exc:  # noqa: BLE001 - the CLI's last line of defence
        if STATE["debug"]:
            raise
        typer.echo(f"error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)", err=True)
        raise typer.Exit(EXIT_FAILURE)


def _build_command():
    """The click command tree, with typer's own default display turned off where the help already says it."""
    command = typer.main.get_command(app)

    def walk(cmd):
        for param in getattr(cmd, "params", []):
            if "[default:" in (getattr(param, "help", None) or ""):
                param.show_default = False
        for sub in getattr(cmd, "commands", {}).values():
            walk(sub)

    walk(command)
    return command


def main(argv: Optional[list[str]] = None) -> int:
    """Console-script entry point: click usage errors become one line and exit code 2."""
    try:
        rv = _build_command()(args=argv, standalone_mode=False, prog_name="redq")
        return rv if isinstance(rv, int) else 0
    except click_exceptions.UsageError as exc:
        hint = f" (see `{exc.ctx.command_path} --help`)" if exc.ctx is not None else ""
        typer.echo(f"error: {exc.format_message()}{hint}", err=True)
        return EXIT_USAGE
    except click_exceptions.Exit as exc:
        return exc.exit_code
    except click_exceptions.Abort:
        typer.echo("interrupted", err=True)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
