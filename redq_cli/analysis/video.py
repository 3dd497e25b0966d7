"""Frames -> mp4 (H.264, yuv420p) and frames -> a captioned PNG strip (the report's Figures 5 and 6).

Everything renders off-screen: envs are made with render_mode="rgb_array" and
SDL is told to use its dummy video driver, so no display or X server is needed.
Files are written under a temporary name in the destination folder and renamed
into place only when complete, so a failure never leaves a partial file.

`record_training_video` is the hook behind `redq train --video-every`: it plays
one deterministic episode on a fresh env with an explicit seed and consumes no
random number from any stream the training run uses.
"""

from __future__ import annotations

import functools
import io
import os
import secrets
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.envs import make_env_with_render_mode, short_name
from redq_cli.errors import RunError
from redq_cli.formatting import hms
from redq_cli.runs.files import write_atomic

DEFAULT_FPS = 30  # for envs whose metadata names no render_fps
STRIP_PAD = 4  # pixels between and around the frames of a strip
STRIP_BACKGROUND = (225, 225, 225)  # light grey, so white-background frames keep their edges
CAPTION_COLOUR = (0, 0, 0)


# ---------------------------------------------------------------------------- envs and names

def make_render_env(env_id: str, env_kwargs: Optional[dict] = None, max_steps: Optional[int] = None):
    """An env that renders RGB arrays off-screen; ConfigError if it cannot."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame-based renderers: no window, no display
    return make_env_with_render_mode(env_id, env_kwargs, "rgb_array", "render off-screen", max_steps)


def env_fps(env) -> int:
    fps = env.metadata.get("render_fps")
    return int(fps) if fps else DEFAULT_FPS


def output_name(experiment_id: str, env_id: str, step: int, episode_index: int, suffix: str) -> str:
    """`<expid>-<Env>-step<k>-ep<i>.<suffix>`, e.g. REDQ_alpha0.2_N5_G5_M2-LunarLander-step20000-ep0.mp4."""
    return f"{experiment_id}-{short_name(env_id)}-step{step}-ep{episode_index}.{suffix}"


def strip_caption(env_id: str, episode_number: int, experiment_id: str, length: int, fps: float) -> str:
    """`LunarLander-v3 EP880 REDQ_alpha0.05_N5_G5_M2 (0:00:03)`: duration = episode length / env fps."""
    return f"{env_id} EP{episode_number} {experiment_id} ({hms(length / fps)})"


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
    """Stream frames into an H.264/yuv420p mp4 at `fps`; the file appears only on a clean exit.

    Use as a context manager: `with Mp4Writer(path, fps) as w: w.append(frame)`.
    """

    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self.size: Optional[tuple[int, int]] = None
        self._tmp = self.path.with_name(f".{self.path.stem}.tmp-{secrets.token_hex(4)}.mp4")
        self._writer = None

    def __enter__(self) -> "Mp4Writer":
        import imageio.v2 as iio

        try:
            # macro_block_size=1: imageio would otherwise rescale 600x400 to a multiple of 16 (608x400);
            # even_frame() already gives the codec the even sizes yuv420p needs.
            self._writer = iio.get_writer(self._tmp, format="FFMPEG", fps=self.fps, codec="libx264",
                                          pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
                                          output_params=["-movflags", "+faststart"])  # playable while loading
        except OSError as exc:
            self._tmp.unlink(missing_ok=True)
            raise RunError(f"cannot write {self.path}: {exc}") from None
        return self

    def append(self, frame: np.ndarray) -> None:
        frame = even_frame(frame)
        if self.size is None:
            self.size = (frame.shape[1], frame.shape[0])
        elif (frame.shape[1], frame.shape[0]) != self.size:
            raise RunError(f"frame size changed mid-episode from {self.size} to {frame.shape[1::-1]}")
        self._writer.append_data(frame)
        self.frames += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self._writer.close()
        except Exception:  # noqa: BLE001 - a failed encode must still remove the temporary file
            self._tmp.unlink(missing_ok=True)
            if exc_type is None:
                raise
            return
        if exc_type is not None or self.frames == 0:
            self._tmp.unlink(missing_ok=True)
            if exc_type is None:
                raise RunError(f"no frames to write to {self.path}")
            return
        os.replace(self._tmp, self.path)


# ---------------------------------------------------------------------------- PNG strip

def strip_indices(n_frames: int, k: int) -> list[int]:
    """k frame indices evenly spaced over 0..n_frames-1, first and last included (fewer if n_frames < k)."""
    if n_frames <= 0:
        return []
    return sorted({int(i) for i in np.linspace(0, n_frames - 1, num=min(k, n_frames)).round()})


# Caption text scales with the width it spans (a full-width strip of 8 frames gets large type), capped at
# a fifth of the frame height so the band never dwarfs the pictures, and never below a legible minimum.
CAPTION_WIDTH_PER_POINT = 35  # pixels of caption width per point of font size
CAPTION_MAX_SHARE = 0.2  # font size at most this share of the frame height
CAPTION_MIN_FONT = 12


def caption_font_size(width: int, frame_height: int) -> int:
    cap = max(CAPTION_MIN_FONT, int(frame_height * CAPTION_MAX_SHARE))
    return int(min(max(CAPTION_MIN_FONT, round(width / CAPTION_WIDTH_PER_POINT)), cap))


def caption_height(width: int, frame_height: int) -> int:
    """Height of the caption band over `width` pixels of frames `frame_height` tall: 1.5x the font, even."""
    return 2 * -(-3 * caption_font_size(width, frame_height) // 4)


def draw_caption(image, text: str, band: int, font_size: int) -> None:
    """Dark `text` left-aligned in the top `band` rows of a PIL image, shrunk if needed to fit its width."""
    from PIL import ImageDraw

    room = image.width - 2 * (STRIP_PAD + 2)
    font = _caption_font(font_size)
    while font_size > 6 and font.getlength(text) > room:
        font_size -= 1
        font = _caption_font(font_size)
    ImageDraw.Draw(image).text((STRIP_PAD + 2, band // 2 + STRIP_PAD // 2), text, fill=CAPTION_COLOUR, font=font,
                               anchor="lm")


@functools.lru_cache(maxsize=32)
def _caption_font(size: int):
    """Pillow's built-in font at `size` points, loaded once (video tiles caption every frame)."""
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def frame_strip(frames: Sequence[np.ndarray], caption: str, cols: int = 0, scale: float = 0.5):
    """A PIL image: a caption band on top, then the frames (scaled) in a grid of `cols` columns (0: one row).

    Size: width W = cols * w + (cols + 1) * STRIP_PAD and height = caption_height(W, h) + rows * h + (rows + 1) *
    STRIP_PAD, where w, h are the scaled frame width and height.
    """
    from PIL import Image

    if not frames:
        raise RunError("no frames for the strip")
    cols = len(frames) if cols <= 0 else min(cols, len(frames))
    rows = -(-len(frames) // cols)
    first = np.asarray(frames[0])
    w, h = max(1, int(round(first.shape[1] * scale))), max(1, int(round(first.shape[0] * scale)))
    width = cols * w + (cols + 1) * STRIP_PAD
    band = caption_height(width, h)
    image = Image.new("RGB", (width, band + rows * h + (rows + 1) * STRIP_PAD), STRIP_BACKGROUND)
    for i, frame in enumerate(frames):
        thumb = Image.fromarray(np.asarray(frame, dtype=np.uint8)).resize((w, h), Image.Resampling.LANCZOS)
        r, c = divmod(i, cols)
        image.paste(thumb, (STRIP_PAD + c * (w + STRIP_PAD), band + STRIP_PAD + r * (h + STRIP_PAD)))
    if caption:
        draw_caption(image, caption, band, caption_font_size(width, h))
    return image


def write_png(image, path: Path) -> Path:
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    try:
        write_atomic(Path(path), buf.getvalue())
    except OSError as exc:
        raise RunError(f"cannot write {path}: {exc}") from None
    return Path(path)


# ---------------------------------------------------------------------------- training hook

def record_training_video(run_dir: Path, cfg: RunConfig, policy, step: int, device,
                          warn: Callable[[str], None] = print) -> Optional[Path]:
    """`train --video-every`: one deterministic episode to runs/x/videos/<expid>-<Env>-step<k>-ep0.mp4.

    The env is fresh and reset with the first training-evaluation seed; deterministic actions draw
    no random numbers, so the training run (and its exact resume) is unchanged. A step recorded
    again after a resume is replaced by the identical video. A video that cannot be made is a
    warning, not the end of a long training run.
    """
    from redq_cli.analysis.rollout import evaluation_seeds, run_episode

    path = Path(run_dir) / "videos" / output_name(cfg.experiment_id, cfg.env_id, step, 0, "mp4")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        env = make_render_env(cfg.env_id, cfg.env_kwargs)
        try:
            with Mp4Writer(path, env_fps(env)) as writer:
                run_episode(env, policy, evaluation_seeds(cfg.seed, 1)[0], device, deterministic=True,
                            render=True, on_frame=writer.append)
        finally:
            env.close()
    except (ConfigError, RunError, OSError) as exc:
        warn(f"warning: no video at step {step}: {exc}")
        return None
    return path
