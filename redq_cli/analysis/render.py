"""`redq render`: episodes of a run's saved policy to mp4 and to captioned PNG frame strips.

Episodes are seeded and played exactly as `redq eval` plays them (same seeds,
deterministic unless --stochastic), off-screen with render_mode="rgb_array".
Default outputs are runs/x/videos/<expid>-<Env>-step<k>-ep<i>.mp4 and
runs/x/frames/<expid>-<Env>-step<k>-ep<i>.png; an existing file is never
replaced (a -1, -2, ... suffix is added). A strip shows K frames evenly spaced
over the episode (first and last included); its caption reads
`<env id> EP<n> <experiment id> (<H:MM:SS>)` where n is the run's training
episode count at the checkpoint plus i and the duration is the episode length
over the env's frame rate (simulated time, whatever --fps the video uses).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from redq_cli.algo.config import ConfigError
from redq_cli.analysis.policy import (
    Policy,
    check_counts,
    choose_run,
    episode_seeds,
    load_policy,
    play,
)
from redq_cli.analysis.strip import (
    frame_label,
    frame_strip,
    strip_caption,
    strip_indices,
    write_png,
)
from redq_cli.errors import RunError
from redq_cli.runs.folders import require_run_dir
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.read_only import outputs_home, writable_dir
from redq_cli.runs.reading import read_run_config
from redq_cli.train.video import Mp4Writer, env_fps, make_render_env, output_name

FILE_SUFFIXES = {".mp4": "video", ".png": "strip"}
MIN_FPS, MAX_FPS = 0.1, 1000.0


@dataclass
class RenderOptions:
    checkpoint: str = "latest"
    episodes: int = 1
    seed: Optional[int] = None
    stochastic: bool = False
    fps: Optional[float] = None  # video playback rate; None: the env's render_fps
    video: bool = True
    strip: bool = False
    strip_frames: int = 8
    strip_cols: int = 0  # 0: one row
    frame_scale: float = 0.5
    tile_scale: float = 1.0  # each tile of a --grid / --checkpoints video
    out: Optional[Path] = None  # a folder, or one .mp4/.png file
    max_steps: Optional[int] = None


@dataclass
class RenderedEpisode:
    index: int
    seed: int
    ret: float
    length: int
    video: Optional[Path]
    strip: Optional[Path]


def check_options(opts: RenderOptions) -> None:
    check_counts(opts.episodes, opts.max_steps)
    if not (opts.video or opts.strip):
        raise ConfigError("nothing to render: --no-video without --frames")
    if opts.strip_frames < 1:
        raise ConfigError(f"--strip-frames must be at least 1, got {opts.strip_frames}")
    if opts.strip_cols < 0:
        raise ConfigError(f"--strip-cols must be >= 0 (0: one row), got {opts.strip_cols}")
    if not 0 < opts.frame_scale <= 4:
        raise ConfigError(f"--frame-scale must be in (0, 4], got {opts.frame_scale}")
    if (
        opts.fps is not None and not MIN_FPS <= opts.fps <= MAX_FPS
    ):  # beyond these ffmpeg fails after the episode
        raise ConfigError(f"--fps must be in [{MIN_FPS:g}, {MAX_FPS:g}], got {opts.fps}")
    if opts.out is not None and opts.out.suffix.lower() in FILE_SUFFIXES:
        kind = FILE_SUFFIXES[opts.out.suffix.lower()]
        wanted = [k for k, on in (("video", opts.video), ("strip", opts.strip)) if on]
        if opts.episodes != 1 or wanted != [kind]:
            raise ConfigError(
                f"--out {opts.out} names one {kind} file: it needs --episodes 1 and "
                f"{'--frames' if kind == 'strip' else 'no --frames'} "
                "(or give a folder for several outputs)"
            )
        if opts.out.exists():
            raise RunError(f"{opts.out} exists; choose another --out (files are never overwritten)")


def output_path(
    policy: Policy, opts: RenderOptions, index: int, kind: str, home: Path
) -> tuple[Path, bool]:
    """(the name an output asks for, whether a -1, -2, ... suffix may be added when it is taken).

    `home` holds the default videos/ and frames/: the run folder, or where runs/read_only.py sends
    the outputs of a run the tool only reads. The name is claimed only when the finished file is
    published (runs/durable.py publish), so two renders at once never write the same file; an
    --out file name is taken exactly or refused.
    """
    suffix, default_dir = ("mp4", "videos") if kind == "video" else ("png", "frames")
    if opts.out is not None and opts.out.suffix.lower() in FILE_SUFFIXES:
        return opts.out, False
    folder = opts.out if opts.out is not None else RunPaths(home).file(default_dir)
    cfg = policy.config
    return folder / output_name(cfg.experiment_id, cfg.env_id, policy.step, index, suffix), True


def output_folders(opts: RenderOptions, home: Path) -> set[Path]:
    if opts.out is not None:
        return {opts.out.parent if opts.out.suffix.lower() in FILE_SUFFIXES else opts.out}
    wanted = (("videos", opts.video), ("frames", opts.strip))
    return {RunPaths(home).file(sub) for sub, on in wanted if on}


def render_run(
    run_dir: Path, opts: RenderOptions, note: Callable[[str], None] = print
) -> list[RenderedEpisode]:
    check_options(opts)
    cfg = read_run_config(require_run_dir(run_dir))
    env = make_render_env(
        cfg.env_id, cfg.env_kwargs, opts.max_steps
    )  # no rgb_array: fail before anything else
    try:
        policy = load_policy(run_dir, opts.checkpoint)
        home = policy.run_dir if opts.out is not None else outputs_home(policy.run_dir, note)
        for folder in output_folders(opts, home):  # an unwritable output fails before playing
            writable_dir(folder)
        results = []
        for index, seed in enumerate(episode_seeds(policy, opts.seed, opts.episodes)):
            result = render_episode(env, policy, opts, index, seed, env_fps(env), home)
            results.append(result)
            written = ", ".join(str(p) for p in (result.video, result.strip) if p is not None)
            note(
                f"episode {index} (seed {seed}): return {result.ret:.2f}, length {result.length} "
                f"-> {written}"
            )
        return results
    finally:
        env.close()


def render_episode(
    env, policy: Policy, opts: RenderOptions, index: int, seed: int, env_rate: int, home: Path
) -> RenderedEpisode:
    """Play one episode, streaming frames to the mp4 and keeping only the strip's frames."""
    keep: set[int] = set()
    if opts.strip:
        # A first pass without rendering gives the length, so only K frames are ever held in memory;
        # the episode is seeded (and stochastic actions use a generator seeded per episode), so the
        # second pass replays it exactly.
        keep = set(
            strip_indices(play(env, policy, seed, opts.stochastic).length + 1, opts.strip_frames)
        )
    kept: dict[int, np.ndarray] = {}
    counter = [0]
    video_path = None

    def on_frame(frame, writer: Optional[Mp4Writer] = None) -> None:
        if not (isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[2] == 3):
            raise ConfigError(
                f"{policy.config.env_id} does not render RGB frames in rgb_array mode "
                f"(got {type(frame).__name__})"
            )
        if counter[0] in keep:
            kept[counter[0]] = np.array(frame, copy=True)
        if writer is not None:
            writer.append(frame)
        counter[0] += 1

    if opts.video:
        asked, numbered = output_path(policy, opts, index, "video", home)
        with Mp4Writer(
            asked, opts.fps or env_rate, "numbered" if numbered else "exclusive"
        ) as writer:
            episode = play(
                env,
                policy,
                seed,
                opts.stochastic,
                render=True,
                on_frame=lambda f: on_frame(f, writer),
            )
        video_path = writer.path
    else:
        episode = play(env, policy, seed, opts.stochastic, render=True, on_frame=on_frame)
    strip_path = None
    if opts.strip:
        if len(kept) != len(keep):
            raise RuntimeError(
                f"episode seed {seed} did not replay identically (length {episode.length})"
            )
        caption = strip_caption(
            policy.config.env_id,
            policy.episode + index,
            policy.config.experiment_id,
            episode.length,
            env_rate,
        )
        image = frame_strip(
            [kept[i] for i in sorted(kept)],
            caption,
            cols=opts.strip_cols,
            scale=opts.frame_scale,
            labels=[frame_label(i, env_rate) for i in sorted(kept)],
        )
        strip_path = write_png(image, *output_path(policy, opts, index, "strip", home))
    return RenderedEpisode(index, seed, episode.ret, episode.length, video_path, strip_path)


def render_command(
    run: Optional[Path], runs_dir: Path, opts: RenderOptions
) -> list[RenderedEpisode]:
    """`redq render`: choose the run, render, print one line per episode."""
    return render_run(choose_run(run, runs_dir), opts)
