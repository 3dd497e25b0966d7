"""`redq render --grid` and `redq render --checkpoints`: videos composed of several episodes.

A grid plays one tile per run side by side, a reel one episode per checkpoint of one run, all from
the same episode seed. Frames are rendered on demand (one frame per tile in memory), composed with
moviepy and written by the project's Mp4Writer; docs/videos.md has the layout, captions and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from PIL import Image

from redq_cli.algo.config import ConfigError
from redq_cli.algo.envs import short_name
from redq_cli.analysis.policy import (
    Policy,
    choose_run,
    episode_seeds,
    load_policy,
    play,
    play_steps,
)
from redq_cli.analysis.render import RenderOptions, check_options
from redq_cli.analysis.strip import (
    STRIP_BACKGROUND,
    caption_font_size,
    caption_height,
    draw_caption,
)
from redq_cli.checks import is_step_text
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.read_only import outputs_home, writable_dir
from redq_cli.train.rollout import evaluation_seeds
from redq_cli.train.video import Mp4Writer, env_fps, make_render_env

GRID_MAX_ONE_ROW = (
    3  # up to this many tiles side by side in one row; more go into a near-square grid
)


@dataclass
class Montage:
    path: Path
    seed: int
    frames: int
    tiles: list["EpisodeTile"]


def parse_checkpoint_list(text: str) -> list[str]:
    """'20000,60000,best' -> ['20000', '60000', 'best']; ConfigError on anything but steps, best,
    latest."""
    items = [item.strip() for item in text.split(",") if item.strip()]
    bad = [item for item in items if not (is_step_text(item) or item in ("best", "latest"))]
    if not items or bad:
        raise ConfigError(
            "--checkpoints takes steps, best or latest separated by commas (e.g. "
            f"20000,60000,best), got {text!r}"
        )
    return items


def even(n: float) -> int:
    """The nearest even integer >= 2 (yuv420p needs even frame sizes)."""
    return max(2, 2 * int(round(n / 2)))


class EpisodeTile:
    """One seeded episode of one agent as captioned frames, rendered in order on demand.

    frame(i) for i past the episode's end holds the last frame; asking for an earlier frame than the
    last one replays the episode from its reset (it is seeded, so it replays identically).
    """

    def __init__(self, env, agent: Policy, seed: int, stochastic: bool, scale: float) -> None:
        self.env, self.agent, self.seed, self.stochastic = env, agent, seed, stochastic
        probe = play(
            env, agent, seed, stochastic
        )  # no frames: only the length and the final return
        self.length, self.ret = probe.length, probe.ret
        self.label = f"{agent.config.experiment_id} s{agent.config.seed} | step {agent.step}"
        # the episode's step iterator; _episode is where it stands, _index its frame number
        self._steps = None
        self._episode = None
        self._index = -1
        raw = self._raw_frame(0)
        self.frame_size = (even(raw.shape[1] * scale), even(raw.shape[0] * scale))
        self.band = caption_height(*self.frame_size)
        self._font = caption_font_size(*self.frame_size)
        self._frame = self._captioned(raw, 0.0)

    @property
    def n_frames(self) -> int:
        return self.length + 1  # the reset frame, then one per step

    @property
    def size(self) -> tuple[int, int]:
        return self.frame_size[0], self.frame_size[1] + self.band

    def caption(self, running_return: float) -> str:
        return f"{self.label} | return {running_return:.1f}"

    def frame(self, index: int) -> np.ndarray:
        index = min(max(index, 0), self.n_frames - 1)
        if index != self._index:
            raw = self._raw_frame(index)
            self._frame = self._captioned(raw, self._episode.ret)
        return self._frame

    def _raw_frame(self, index: int) -> np.ndarray:
        if index < self._index or self._steps is None:
            self._steps, self._index = (
                play_steps(self.env, self.agent, self.seed, self.stochastic),
                -1,
            )
        while self._index < index:
            try:
                self._episode = next(self._steps)
            except StopIteration:
                self._episode = None
            self._index += 1
            if self._episode is None or (
                self._index == self.length and self._episode.ret != self.ret
            ):
                raise RuntimeError(
                    f"episode seed {self.seed} did not replay identically (length {self.length})"
                )
        frame = self.env.render()
        if not (isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[2] == 3):
            raise ConfigError(
                f"{self.agent.config.env_id} does not render RGB frames in rgb_array mode"
            )
        return frame

    def _captioned(self, raw: np.ndarray, running_return: float) -> np.ndarray:
        image = Image.new("RGB", self.size, STRIP_BACKGROUND)
        picture = Image.fromarray(np.asarray(raw, dtype=np.uint8))
        if picture.size != self.frame_size:
            picture = picture.resize(self.frame_size, Image.Resampling.LANCZOS)
        image.paste(picture, (0, self.band))
        draw_caption(image, self.caption(running_return), self.band, self._font)
        return np.asarray(image)


# ---------------------------------------------------------------------------- composition (moviepy)


def tile_clip(tile: EpisodeTile, frames: int, fps: float):
    """A moviepy clip of `frames` frames of the tile (holding its last frame past the episode's
    end)."""
    from moviepy import VideoClip

    return VideoClip(frame_function=lambda t: tile.frame(int(t * fps)), duration=frames / fps)


def grid_shape(n: int) -> tuple[int, int]:
    """(rows, cols): one row up to GRID_MAX_ONE_ROW tiles, else ceil(sqrt(n)) columns."""
    cols = n if n <= GRID_MAX_ONE_ROW else math.ceil(math.sqrt(n))
    return -(-n // cols), cols


def compose_grid(tiles: list[EpisodeTile], fps: float):
    """All tiles playing at once, as long as the longest episode; empty cells are the caption
    grey."""
    from moviepy import ColorClip, clips_array

    frames = max(t.n_frames for t in tiles)
    clips = [tile_clip(t, frames, fps) for t in tiles]
    rows, cols = grid_shape(len(tiles))
    clips += [
        ColorClip(tiles[0].size, color=STRIP_BACKGROUND, duration=frames / fps)
        for _ in range(rows * cols - len(tiles))
    ]
    return clips_array(
        [clips[r * cols : (r + 1) * cols] for r in range(rows)], bg_color=STRIP_BACKGROUND
    ), frames


def compose_reel(tiles: list[EpisodeTile], fps: float):
    """The tiles' episodes one after the other."""
    from moviepy import concatenate_videoclips

    clips = [tile_clip(t, t.n_frames, fps) for t in tiles]
    return concatenate_videoclips(clips, method="chain"), sum(t.n_frames for t in tiles)


def write_clip(clip, frames: int, fps: float, path: Path, publish_as: str = "numbered") -> Path:
    """`frames` frames of a moviepy clip, each taken at the middle of its interval, to an H.264 mp4.

    Sampling at (k + 0.5) / fps keeps every sample half a frame away from the clip boundaries, which
    moviepy computes as floating-point sums of durations.
    """
    with Mp4Writer(path, fps, publish_as) as writer:
        for k in range(frames):
            writer.append(clip.get_frame((k + 0.5) / fps))
    return writer.path


# ---------------------------------------------------------------------------- the commands


def check_montage_options(opts: RenderOptions) -> None:
    if opts.strip:
        raise ConfigError(
            "--grid and --checkpoints write one mp4; --frames strips are for a single checkpoint"
        )
    check_options(opts)


def montage_path(opts: RenderOptions, default_dir: Path, name: str) -> tuple[Path, str]:
    """(the name the video asks for, how it is published: exactly an --out file, else the next free
    name)."""
    if opts.out is not None and opts.out.suffix.lower() == ".mp4":
        return opts.out, "exclusive"
    return (opts.out if opts.out is not None else default_dir) / name, "numbered"


def render_montage(
    agents: list[Policy],
    seeds: list[int],
    opts: RenderOptions,
    compose,
    name: Callable[[int], str],
    note: Callable[[str], None],
) -> list[Montage]:
    """One video per seed, each of one tile per agent, composed by `compose` (compose_grid or
    compose_reel)."""
    envs = []
    try:
        for (
            agent
        ) in agents:  # every env first: one that cannot render fails before any episode is played
            envs.append(
                make_render_env(agent.config.env_id, agent.config.env_kwargs, opts.max_steps)
            )
        # the first RUN's videos/, or where runs/read_only.py sends those of a run only read
        home = agents[0].run_dir if opts.out is not None else outputs_home(agents[0].run_dir, note)
        folder = RunPaths(home).file("videos")
        writable_dir(
            montage_path(opts, folder, "probe.mp4")[0].parent
        )  # an unwritable output fails before playing
        results = []
        for index, seed in enumerate(seeds):
            tiles = [
                EpisodeTile(env, agent, seed, opts.stochastic, opts.tile_scale)
                for env, agent in zip(envs, agents)
            ]
            fps = opts.fps or env_fps(envs[0])
            clip, frames = compose(tiles, fps)
            path = write_clip(clip, frames, fps, *montage_path(opts, folder, name(index)))
            results.append(Montage(path, seed, frames, tiles))
            note(f"episode {index} (seed {seed}) -> {path}")
            for tile in tiles:
                note(
                    f"  {tile.agent.run_dir} step {tile.agent.step}: return {tile.ret:.2f}, length "
                    f"{tile.length}"
                )
        return results
    finally:
        for env in envs:
            env.close()


def render_grid(
    runs: list[Path], opts: RenderOptions, note: Callable[[str], None] = print
) -> list[Montage]:
    """`redq render RUN RUN ... --grid`."""
    check_montage_options(opts)
    if len(runs) < 2:
        raise ConfigError("--grid needs at least two runs")
    agents = [load_policy(choose_run(run), opts.checkpoint) for run in runs]
    env_ids = sorted({a.config.env_id for a in agents})
    if len(env_ids) > 1:
        raise ConfigError(
            f"--grid compares runs of one env (same seed, same terrain); got {', '.join(env_ids)}"
        )
    seeds = evaluation_seeds(
        agents[0].config.seed if opts.seed is None else opts.seed, opts.episodes
    )
    env = short_name(env_ids[0])
    return render_montage(
        agents, seeds, opts, compose_grid, lambda i: f"grid-{env}-{len(runs)}runs-ep{i}.mp4", note
    )


def render_reel(
    run: Optional[Path],
    runs_dir: Path,
    checkpoints: list[str],
    opts: RenderOptions,
    note: Callable[[str], None] = print,
) -> list[Montage]:
    """`redq render RUN --checkpoints 20000,60000,best`: every checkpoint is found before anything
    is played."""
    check_montage_options(opts)
    run_dir = choose_run(run, runs_dir)
    agents = [load_policy(run_dir, which) for which in checkpoints]
    first = agents[0]
    steps = f"step{agents[0].step}-{agents[-1].step}" if len(agents) > 1 else f"step{first.step}"
    name = (
        f"{first.config.experiment_id}-{short_name(first.config.env_id)}-reel{len(agents)}-{steps}"
    )
    return render_montage(
        agents,
        episode_seeds(first, opts.seed, opts.episodes),
        opts,
        compose_reel,
        lambda i: f"{name}-ep{i}.mp4",
        note,
    )


def render_montage_command(
    runs: list[Path], runs_dir: Path, grid: bool, checkpoints: Optional[str], opts: RenderOptions
) -> list[Montage]:
    """`redq render` with --grid, --checkpoints or several RUNs."""
    if grid and checkpoints is not None:
        raise ConfigError(
            "choose one of --grid (several runs) and --checkpoints (one run's progress)"
        )
    if grid:
        return render_grid(runs, opts)
    if checkpoints is None:
        raise ConfigError("several RUNs need --grid (one video of them side by side)")
    if len(runs) > 1:
        raise ConfigError("--checkpoints makes a reel of one run; give one RUN")
    return render_reel(
        runs[0] if runs else None, runs_dir, parse_checkpoint_list(checkpoints), opts
    )
