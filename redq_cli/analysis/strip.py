"""Frames -> a captioned PNG strip (the report's Figures 5 and 6), and the caption drawing video
tiles share.

The mp4 writing and the off-screen render env are train/video.py (the trainer records videos too).
A PNG is written under a temporary name and renamed into place only when complete.
"""

from __future__ import annotations

import functools
import io
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from redq_cli.errors import RunError
from redq_cli.formatting import hms
from redq_cli.runs.durable import write_new

STRIP_PAD = 4  # pixels between and around the frames of a strip
STRIP_BACKGROUND = (225, 225, 225)  # light grey, so white-background frames keep their edges
CAPTION_COLOUR = (0, 0, 0)


def strip_caption(
    env_id: str, episode_number: int, experiment_id: str, length: int, fps: float
) -> str:
    """`LunarLander-v3 EP880 REDQ_alpha0.05_N5_G5_M2 (0:00:03)`: duration = episode length / env
    fps."""
    return f"{env_id} EP{episode_number} {experiment_id} ({hms(length / fps)})"


# ---------------------------------------------------------------------------- PNG strip


def strip_indices(n_frames: int, k: int) -> list[int]:
    """k frame indices evenly spaced over 0..n_frames-1, first and last included (fewer if n_frames
    < k)."""
    if n_frames <= 0:
        return []
    return sorted({int(i) for i in np.linspace(0, n_frames - 1, num=min(k, n_frames)).round()})


# Caption text scales with the width it spans (a full-width strip of 8 frames gets large type),
# capped at a fifth of the frame height so the band never dwarfs the pictures, and never below a
# legible minimum.
CAPTION_WIDTH_PER_POINT = 35  # pixels of caption width per point of font size
CAPTION_MAX_SHARE = 0.2  # font size at most this share of the frame height
CAPTION_MIN_FONT = 12


def caption_font_size(width: int, frame_height: int) -> int:
    cap = max(CAPTION_MIN_FONT, int(frame_height * CAPTION_MAX_SHARE))
    return int(min(max(CAPTION_MIN_FONT, round(width / CAPTION_WIDTH_PER_POINT)), cap))


def caption_height(width: int, frame_height: int) -> int:
    """Height of the caption band over `width` pixels of frames `frame_height` tall: 1.5x the font,
    even."""
    return 2 * -(-3 * caption_font_size(width, frame_height) // 4)


def draw_caption(image, text: str, band: int, font_size: int) -> None:
    """Dark `text` left-aligned in the top `band` rows of a PIL image, shrunk if needed to fit its
    width."""
    room = image.width - 2 * (STRIP_PAD + 2)
    font = _caption_font(font_size)
    while font_size > 6 and font.getlength(text) > room:
        font_size -= 1
        font = _caption_font(font_size)
    ImageDraw.Draw(image).text(
        (STRIP_PAD + 2, band // 2 + STRIP_PAD // 2),
        text,
        fill=CAPTION_COLOUR,
        font=font,
        anchor="lm",
    )


@functools.lru_cache(maxsize=32)
def _caption_font(size: int):
    """Pillow's built-in font at `size` points, loaded once (video tiles caption every frame)."""
    return ImageFont.load_default(size=size)


def frame_label(step: int, fps: float) -> str:
    """What a strip's frame says of itself: its step in the episode and the time it shows
    ('t 120  2.4 s')."""
    return f"t {step}  {step / fps:.1f} s"


def frame_strip(
    frames: Sequence[np.ndarray],
    caption: str,
    cols: int = 0,
    scale: float = 0.5,
    labels: Sequence[str] = (),
):
    """A PIL image: a caption band on top, then the frames (scaled) in a grid of `cols` columns (0:
    one row), each with its label (if given) in its top-left corner, so a reader sees when in the
    episode it was.

    Size: width W = cols * w + (cols + 1) * STRIP_PAD and height = caption_height(W, h) + rows * h +
    (rows + 1) * STRIP_PAD, where w, h are the scaled frame width and height.
    """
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
        thumb = Image.fromarray(np.asarray(frame, dtype=np.uint8)).resize(
            (w, h), Image.Resampling.LANCZOS
        )
        r, c = divmod(i, cols)
        x, y = STRIP_PAD + c * (w + STRIP_PAD), band + STRIP_PAD + r * (h + STRIP_PAD)
        image.paste(thumb, (x, y))
        if i < len(labels):
            draw_label(image, labels[i], (x, y), max(8, h // 14))
    if caption:
        draw_caption(image, caption, band, caption_font_size(width, h))
    return image


def draw_label(image, text: str, corner: tuple[int, int], size: int) -> None:
    """Dark text on a light box at `corner`: readable on the sky and on the ground alike."""
    draw = ImageDraw.Draw(image)
    font = _caption_font(size)
    x, y = corner
    left, top, right, bottom = draw.textbbox((x + 3, y + 2), text, font=font)
    draw.rectangle((left - 2, top - 1, right + 2, bottom + 1), fill=(245, 245, 245))
    draw.text((x + 3, y + 2), text, fill=(20, 20, 20), font=font)


def write_png(image, path: Path, numbered: bool = True) -> Path:
    """The image as a new PNG at `path` (or the next free -1, -2, ... name when `numbered`), written
    then published (runs/durable.py write_new); returns the name it got."""
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return write_new(Path(path), buf.getvalue(), numbered)
