"""Frames -> mp4 (H.264, yuv420p), and the training video behind `redq train --video-every`.

Why this sits in train/: the trainer records videos while it trains, and a layer may only use its
own or lower layers, so the mp4 writing lives at the lowest layer that needs it. Nothing here
depends on analysis/ (it uses algo/envs, runs/ and the rollout in train/rollout.py);
`redq render`, `watch` and `montage` (analysis/) use the same writer from here. The captioned PNG
strips (the report's Figures 5 and 6) are analysis/strip.py.

Everything renders off-screen: envs are made with render_mode="rgb_array" and
SDL is told to use its dummy video driver, so no display or X server is needed.
Files are written under a temporary name in the destination folder and renamed
into place only when complete, so a failure never leaves a partial file.

`record_training_video` plays one deterministic episode on a fresh env with an explicit seed and
consumes no random number from any stream the training run uses.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.envs import make_env_with_render_mode, short_name
from redq_cli.errors import OutputWriteError, RunError, first_line
from redq_cli.runs.durable import publish, temporary_sibling
from redq_cli.runs.paths import RunPaths
from redq_cli.train.rollout import evaluation_seeds, run_episode

DEFAULT_FPS = 30  # for envs whose metadata names no render_fps


# ---------------------------------------------------------------------------- envs and names


def make_render_env(
    env_id: str, env_kwargs: Optional[dict] = None, max_steps: Optional[int] = None
):
    """An env that renders RGB arrays off-screen; ConfigError if it cannot."""
    os.environ.setdefault(
        "SDL_VIDEODRIVER", "dummy"
    )  # pygame-based renderers: no window, no display
    return make_env_with_render_mode(
        env_id, env_kwargs, "rgb_array", "render off-screen", max_steps
    )


def env_fps(env) -> int:
    fps = env.metadata.get("render_fps")
    return int(fps) if fps else DEFAULT_FPS


def output_name(experiment_id: str, env_id: str, step: int, episode_index: int, suffix: str) -> str:
    """`<expid>-<Env>-step<k>-ep<i>.<suffix>`, e.g.
    REDQ_alpha0.2_N5_G5_M2-LunarLander-step20000-ep0.mp4."""
    return f"{experiment_id}-{short_name(env_id)}-step{step}-ep{episode_index}.{suffix}"


# ---------------------------------------------------------------------------- mp4


def even_frame(frame: np.ndarray) -> np.ndarray:
    """yuv420p needs even width and height: repeat the last row/column when one is odd."""
    frame = np.asarray(frame, dtype=np.uint8)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise RunError(f"expected RGB frames of shape (H, W, 3), got {frame.shape}")
    pad_h, pad_w = frame.shape[0] % 2, frame.shape[1] % 2
    if pad_h or pad_w:
        frame = np.pad(frame, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
    return frame


class Mp4Writer:
    """Stream frames into an H.264/yuv420p mp4 at `fps`; the file appears only on a clean exit,
    complete.

    Use as a context manager: `with Mp4Writer(path, fps) as w: w.append(frame)`; `w.path` is then
    the name the video was published under. The encoder writes a temporary file; on exit it is
    decoded again and must hold every frame appended (the video library does not report a failed
    close, e.g. on a full disk) before it gets its name: `publish` ("numbered": the next free name,
    "exclusive": exactly `path` or a RunError, "replace": over `path`, for the training video of a
    step). A video that cannot be completed is an OutputWriteError (exit 1) and leaves no file.
    """

    def __init__(self, path: Path, fps: float, publish_as: str = "numbered") -> None:
        self.path = Path(path)
        self.fps = fps
        self.publish_as = publish_as
        self.frames = 0
        self.size: Optional[tuple[int, int]] = None
        self._tmp = temporary_sibling(self.path)
        self._writer = None

    def __enter__(self) -> "Mp4Writer":
        # the trainer imports this module; imageio loads only when a video is made
        import imageio.v2 as iio

        try:
            # macro_block_size=1: imageio would otherwise rescale 600x400 to a multiple of 16
            # (608x400); even_frame() already gives the codec the even sizes yuv420p needs.
            self._writer = iio.get_writer(
                self._tmp,
                format="FFMPEG",
                fps=self.fps,
                codec="libx264",
                pixelformat="yuv420p",
                macro_block_size=1,
                ffmpeg_log_level="error",
                output_params=["-movflags", "+faststart"],
            )  # playable while loading
        except OSError as exc:
            self._tmp.unlink(missing_ok=True)
            raise RunError(f"cannot write {self.path}: {exc}") from None
        return self

    def append(self, frame: np.ndarray) -> None:
        frame = even_frame(frame)
        if self.size is None:
            self.size = (frame.shape[1], frame.shape[0])
        elif (frame.shape[1], frame.shape[0]) != self.size:
            raise RunError(
                f"frame size changed mid-episode from {self.size} to {frame.shape[1::-1]}"
            )
        self._writer.append_data(frame)
        self.frames += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self._writer.close()
        except Exception as close_error:  # noqa: BLE001 - a failed encode must still remove the temporary file
            self._tmp.unlink(missing_ok=True)
            if exc_type is None:
                raise OutputWriteError(
                    f"cannot write {self.path}: the encoder failed ({first_line(close_error)}); "
                    "no file was left"
                ) from None
            return
        if exc_type is not None or self.frames == 0:
            self._tmp.unlink(missing_ok=True)
            if exc_type is None:
                raise RunError(f"no frames to write to {self.path}")
            return
        found = frames_in(self._tmp)
        if found != self.frames:
            self._tmp.unlink(missing_ok=True)
            raise OutputWriteError(
                f"cannot write {self.path}: the finished file holds {found} of {self.frames} "
                "frames (disk full?); no file was left"
            )
        if self.publish_as == "replace":
            os.replace(self._tmp, self.path)
        else:
            self.path = publish(self._tmp, self.path, numbered=self.publish_as == "numbered")


def frames_in(path: Path) -> int:
    """Frames an mp4 decodes to (0 when it cannot be read at all): the check of a finished video."""
    import imageio_ffmpeg

    try:
        return imageio_ffmpeg.count_frames_and_secs(str(path))[0]
    except (RuntimeError, OSError, ValueError):
        return 0


# ---------------------------------------------------------------------------- training hook


def record_training_video(
    run_dir: Path, cfg: RunConfig, policy, step: int, device, warn: Callable[[str], None] = print
) -> Optional[Path]:
    """`train --video-every`: one deterministic episode to
    runs/x/videos/<expid>-<Env>-step<k>-ep0.mp4.

    The env is fresh and reset with the first training-evaluation seed; deterministic actions draw
    no random numbers, so the training run (and its exact resume) is unchanged. A step recorded
    again after a resume is replaced by the identical video. A video that cannot be made is a
    warning, not the end of a long training run.
    """
    try:
        path = RunPaths(run_dir).folder("videos") / output_name(
            cfg.experiment_id, cfg.env_id, step, 0, "mp4"
        )
        env = make_render_env(cfg.env_id, cfg.env_kwargs)
        try:
            with Mp4Writer(path, env_fps(env), publish_as="replace") as writer:
                run_episode(
                    env,
                    policy,
                    evaluation_seeds(cfg.seed, 1)[0],
                    device,
                    deterministic=True,
                    render=True,
                    on_frame=writer.append,
                )
        finally:
            env.close()
    except (ConfigError, RunError, OSError, OutputWriteError) as exc:
        warn(f"warning: no video at step {step}: {exc}")
        return None
    return path
