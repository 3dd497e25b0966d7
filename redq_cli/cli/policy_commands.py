"""The commands that play a saved policy: `redq eval`, `redq render` and `redq watch`. No maths
here."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer

from redq_cli.cli.app import app, guard

# The options of commands that play a saved policy (eval, render, watch), each written once here.
RunArgument = Annotated[
    Optional[Path],
    typer.Argument(help="Run folder. [default: the most recently updated run under --runs-dir]"),
]
CheckpointOption = Annotated[
    str, typer.Option("--checkpoint", help="latest, best or a step number. [default: latest]")
]
# --seed of eval and watch; render's also says which run's seed a --grid takes.
EPISODE_SEED_HELP = (
    "Episode i resets with seed 10000000 + 1000*SEED + i (as training evaluations do)."
)
EpisodeSeedOption = Annotated[
    Optional[int], typer.Option("--seed", help=f"{EPISODE_SEED_HELP} [default: the run's seed]")
]
RenderSeedOption = Annotated[
    Optional[int],
    typer.Option(
        "--seed",
        help=f"{EPISODE_SEED_HELP} [default: the run's seed; with --grid, the first RUN's]",
    ),
]
StochasticOption = Annotated[
    bool,
    typer.Option(
        "--stochastic", help="Sample actions from the policy instead of tanh(mean). [default: off]"
    ),
]
MaxStepsOption = Annotated[
    Optional[int],
    typer.Option(
        "--max-steps", help="Cut episodes after this many steps. [default: the env's time limit]"
    ),
]
LatestRunsDirOption = Annotated[
    Path,
    typer.Option(
        "--runs-dir", help="Where to look for the latest run when RUN is omitted. [default: runs]"
    ),
]
# Where the outputs of reading RUN go when it is a published record or not writable (read_only.py).
READ_ONLY_HOME = "redq-output/<RUN name>/ when RUN is a published record or not writable"


@app.command("eval")
def eval_command(
    run: RunArgument = None,
    checkpoint: CheckpointOption = "latest",
    episodes: int = typer.Option(20, "--episodes", help="Evaluation episodes. [default: 20]"),
    seed: EpisodeSeedOption = None,
    stochastic: StochasticOption = False,
    bias: bool = typer.Option(
        False,
        "--bias",
        help=(
            "Also report the critics' normalised Q bias against soft Monte Carlo returns (see "
            "docs). [default: off]"
        ),
    ),
    max_steps: MaxStepsOption = None,
    runs_dir: LatestRunsDirOption = Path("runs"),
    json_out: bool = typer.Option(
        False,
        "--json",
        help=(
            "Print one JSON document (per-episode returns, lengths, summary) on stdout. [default: "
            "off]"
        ),
    ),
    out: Optional[Path] = typer.Option(
        None,
        "--out",
        help="Folder to append eval_results.jsonl in, or one .jsonl file to append "
        f"to. [default: RUN; {READ_ONLY_HOME}]",
    ),
):
    """Score a run's saved policy over seeded episodes.

    Each result is also appended to eval_results.jsonl."""
    from redq_cli.analysis.evaluation import evaluate_command

    guard(
        lambda: evaluate_command(
            run, runs_dir, checkpoint, episodes, seed, stochastic, bias, max_steps, json_out, out
        )
    )


@app.command()
def render(
    runs: Optional[List[Path]] = typer.Argument(
        None,
        metavar="RUN",
        help=(
            "Run folder (several with --grid). [default: the most recently updated run under "
            "--runs-dir]"
        ),
    ),
    grid: bool = typer.Option(
        False,
        "--grid",
        help=(
            "One mp4 of the RUNs side by side (to the first RUN's videos/), every tile captioned "
            "with experiment id, step and return so far, all reset with the same episode seed; a "
            "tile whose episode has ended holds its last frame. [default: off]"
        ),
    ),
    checkpoints: Optional[str] = typer.Option(
        None,
        "--checkpoints",
        help=(
            "Learning-progress reel of one RUN: comma list of checkpoint steps, best, latest (e.g. "
            "20000,60000,best), one episode each with the same seed, played in that order. "
            "[default: none]"
        ),
    ),
    frames: bool = typer.Option(
        False,
        "--frames",
        help=(
            "Write a captioned PNG frame strip (to RUN/frames/) instead of the mp4. [default: off]"
        ),
    ),
    video: Optional[bool] = typer.Option(
        None,
        "--video/--no-video",
        help="Write the mp4 (to RUN/videos/). [default: on, off with --frames]",
    ),
    strip_frames: int = typer.Option(
        8, "--strip-frames", help="Frames in a strip, evenly spaced over the episode. [default: 8]"
    ),
    strip_cols: int = typer.Option(
        0,
        "--strip-cols",
        help="Strip columns (frames wrap into rows); 0 puts all in one row. [default: 0]",
    ),
    frame_scale: Optional[float] = typer.Option(
        None,
        "--frame-scale",
        help=(
            "Scale of each frame in the strip, or of each tile with --grid/--checkpoints."
            " [default: 0.5 in strips, 1 in tiles]"
        ),
    ),
    out: Optional[Path] = typer.Option(
        None,
        "--out",
        help="Output folder, or one .mp4/.png file for a single output. "
        f"[default: RUN/videos, RUN/frames; videos/ and frames/ of {READ_ONLY_HOME}]",
    ),
    episodes: int = typer.Option(
        1, "--episodes", help="Episodes to render (ep0, ep1, ...). [default: 1]"
    ),
    checkpoint: CheckpointOption = "latest",
    seed: RenderSeedOption = None,
    stochastic: StochasticOption = False,
    fps: Optional[float] = typer.Option(
        None, "--fps", help="Video frame rate. [default: the env's, 50 for Box2D]"
    ),
    max_steps: MaxStepsOption = None,
    runs_dir: LatestRunsDirOption = Path("runs"),
):
    """Render episodes to an H.264 mp4 and/or a PNG frame strip.

    They are rendered off-screen, the strip captioned; --grid compares runs, --checkpoints shows one
    run's progress."""
    from redq_cli.analysis.render import RenderOptions, render_command

    opts = RenderOptions(
        checkpoint=checkpoint,
        episodes=episodes,
        seed=seed,
        stochastic=stochastic,
        fps=fps,
        video=(not frames) if video is None else video,
        strip=frames,
        strip_frames=strip_frames,
        strip_cols=strip_cols,
        frame_scale=0.5 if frame_scale is None else frame_scale,
        tile_scale=1.0 if frame_scale is None else frame_scale,
        out=out,
        max_steps=max_steps,
    )
    runs = runs or []
    if grid or checkpoints is not None or len(runs) > 1:
        from redq_cli.analysis.montage import render_montage_command

        guard(lambda: render_montage_command(runs, runs_dir, grid, checkpoints, opts))
        return
    guard(lambda: render_command(runs[0] if runs else None, runs_dir, opts))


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
    """Play a run's saved policy in a window.

    It needs a display; without one, use `redq render`."""
    from redq_cli.analysis.watch import watch_command

    guard(lambda: watch_command(run, runs_dir, checkpoint, episodes, seed, stochastic, max_steps))
