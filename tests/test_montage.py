"""`redq render --grid`, `redq render --checkpoints` and `train --milestone-every`: decoded videos,
kept steps."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY, redq

from redq_cli.algo.config import RunConfig
from redq_cli.algo.field_roles import resume_config
from redq_cli.analysis.montage import (
    compose_grid,
    compose_reel,
    grid_shape,
    parse_checkpoint_list,
    write_clip,
)
from redq_cli.analysis.strip import caption_height


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path]:
    """Two tiny SAC runs on Pendulum-v1 (500x500 frames, 30 fps) with different experiment ids.

    a: checkpoints every 100 steps, --keep 1, milestones every 200 -> steps 200 and 400 remain.
    b: no periodic checkpoints, --keep 1, milestones every 150 -> steps 150 and 300 remain.
    """
    runs = tmp_path_factory.mktemp("runs")
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "400",
        "--eval-every",
        "400",
        "--eval-episodes",
        "1",
        "--save-every",
        "100",
        "--keep",
        "1",
        "--milestone-every",
        "200",
        *TINY,
        "--runs-dir",
        runs,
        "--name",
        "a",
        check=True,
    )
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--alpha",
        "0.1",
        "--steps",
        "300",
        "--eval-every",
        "0",
        "--save-every",
        "0",
        "--keep",
        "1",
        "--milestone-every",
        "150",
        *TINY,
        "--runs-dir",
        runs,
        "--name",
        "b",
        check=True,
    )
    return runs / "a", runs / "b"


def decode(path: Path) -> tuple[np.ndarray, dict]:
    import imageio.v2 as iio

    reader = iio.get_reader(path, format="FFMPEG")
    try:
        return np.stack([np.asarray(f, dtype=np.int16) for f in reader]), reader.get_meta_data()
    finally:
        reader.close()


def stream_info(path: Path) -> str:
    """ffmpeg's own description of the file's streams
    (ffprobe may be absent; imageio-ffmpeg ships ffmpeg)."""
    import imageio_ffmpeg

    proc = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
        capture_output=True,
        text=True,
    )
    return proc.stderr


def steps_kept(run: Path) -> list[int]:
    return sorted(int(p.name.split("-")[1]) for p in (run / "checkpoints").glob("step-*"))


# ---------------------------------------------------------------------------- milestones


def test_milestone_checkpoints_survive_rotation_and_are_saved_without_save_every(two_runs):
    a, b = two_runs
    assert steps_kept(a) == [
        200,
        400,
    ]  # 100 and 300 rotated away by --keep 1, the milestone 200 kept
    assert steps_kept(b) == [150, 300]  # --save-every 0: the trainer saved the milestone 150 itself


def test_milestone_every_is_resume_safe_and_old_configs_load():
    cfg = RunConfig()
    old = {
        k: v for k, v in cfg.to_json().items() if k != "milestone_every"
    }  # config.json of an earlier version
    assert RunConfig.from_json(old).milestone_every == 0
    assert (
        resume_config(RunConfig.from_json(old), {"milestone_every": 5000}).milestone_every == 5000
    )


# ---------------------------------------------------------------------------- grid


def test_grid_tiles_side_by_side_captioned_and_seeded_alike(two_runs):
    a, b = two_runs
    code, out, err = redq("render", a, b, "--grid", "--max-steps", "12", "--frame-scale", "0.5")
    assert code == 0, err
    path = a / "videos" / "grid-Pendulum-2runs-ep0.mp4"
    assert str(path) in out and "length 12" in out
    frames, meta = decode(path)
    band = caption_height(250, 250)
    assert frames.shape == (
        13,
        band + 250,
        2 * 250,
        3,
    )  # reset frame + 12 steps; 2 tiles of 250 x (band + 250)
    assert (
        meta["codec"] == "h264"
        and "yuv420p" in meta["pix_fmt"]
        and meta["fps"] == pytest.approx(30)
    )
    info = stream_info(path)
    assert "Video: h264" in info and "yuv420p" in info and "500x" in info
    left, right = frames[:, :, :250], frames[:, :, 250:]
    # Captions: the experiment ids differ between the tiles, and the running return changes a
    # caption over time.
    assert np.abs(left[0, :band] - right[0, :band]).mean() > 2
    assert np.abs(left[0, :band] - left[-1, :band]).mean() > 0.5
    # The same episode seed: both pendulums start from the same state, so the reset pictures agree.
    assert np.abs(left[0, band:] - right[0, band:]).mean() < 1.0
    first = path.read_bytes()
    code, out, err = redq("render", a, b, "--grid", "--max-steps", "3", "--frame-scale", "0.5")
    assert code == 0 and path.read_bytes() == first  # never overwritten
    assert decode(path.with_name(path.stem + "-1.mp4"))[0].shape[0] == 4


class ColourTile:
    """A stand-in for EpisodeTile: frame i is uniformly grey level `base + 4 i`, held after the
    last."""

    def __init__(self, length: int, base: int, size=(32, 24)) -> None:
        self.length, self.base, self.size = length, base, size

    @property
    def n_frames(self) -> int:
        return self.length + 1

    def frame(self, index: int) -> np.ndarray:
        index = min(index, self.n_frames - 1)
        return np.full((self.size[1], self.size[0], 3), self.base + 4 * index, dtype=np.uint8)


def test_grid_of_unequal_episodes_holds_the_finished_tile_and_fills_empty_cells(tmp_path):
    tiles = [
        ColourTile(3, 20),
        ColourTile(8, 30),
        ColourTile(1, 40),
        ColourTile(5, 50),
        ColourTile(2, 60),
    ]
    assert (
        grid_shape(2) == (1, 2)
        and grid_shape(3) == (1, 3)
        and grid_shape(4) == (2, 2)
        and grid_shape(5) == (2, 3)
    )
    clip, count = compose_grid(tiles, fps=25)
    frames, _ = decode(write_clip(clip, count, 25, tmp_path / "grid.mp4"))
    assert count == 9 and frames.shape == (
        9,
        2 * 24,
        3 * 32,
        3,
    )  # 5 tiles in a 2 x 3 grid, as long as the longest

    def level(frame, r, c):
        return frame[r * 24 + 4 : (r + 1) * 24 - 4, c * 32 + 4 : (c + 1) * 32 - 4].mean()

    for k, frame in enumerate(frames):
        assert level(frame, 0, 0) == pytest.approx(
            20 + 4 * min(k, 3), abs=2
        )  # ended at 3: holds its last frame
        assert level(frame, 0, 1) == pytest.approx(30 + 4 * k, abs=2)
        assert level(frame, 1, 0) == pytest.approx(50 + 4 * min(k, 5), abs=2)
        assert level(frame, 1, 2) == pytest.approx(225, abs=3)  # the empty cell: caption grey


def test_reel_concatenates_exact_frame_counts(tmp_path):
    # 29 frames at 25 fps is where int(duration * fps) in floating point loses a frame.
    tiles = [ColourTile(28, 0), ColourTile(56, 5)]
    clip, count = compose_reel(tiles, fps=25)
    frames, _ = decode(write_clip(clip, count, 25, tmp_path / "reel.mp4"))
    assert count == 29 + 57 and frames.shape[0] == count
    levels = frames.mean(axis=(1, 2, 3))
    expected = [4 * i for i in range(29)] + [5 + 4 * i for i in range(57)]
    assert np.allclose(
        levels, expected, atol=1.5
    )  # each frame from its own clip, none lost at the boundary


# ---------------------------------------------------------------------------- reel


def test_checkpoint_reel_plays_each_checkpoint_with_its_step_in_the_caption(two_runs):
    a, _ = two_runs
    code, out, err = redq(
        "render",
        a,
        "--checkpoints",
        "200,best",
        "--max-steps",
        "10",
        "--frame-scale",
        "0.5",
        "--out",
        a / "reels",
    )
    assert code == 0, err
    path = a / "reels" / "SAC_alphaauto-Pendulum-reel2-step200-400-ep0.mp4"
    frames, meta = decode(path)
    band = caption_height(250, 250)
    assert frames.shape == (22, band + 250, 250, 3) and meta["codec"] == "h264"
    # Frames 0 and 11 are both reset frames (same seed, return 0.0): the picture agrees, the step
    # caption does not.
    assert np.abs(frames[0, band:] - frames[11, band:]).mean() < 1.0
    assert np.abs(frames[0, :band] - frames[11, :band]).mean() > 0.3


def test_a_missing_checkpoint_names_the_steps_that_exist(two_runs):
    a, _ = two_runs
    before = sorted(p.name for p in (a / "videos").iterdir()) if (a / "videos").exists() else []
    code, _, err = redq("render", a, "--checkpoints", "100,best")
    assert code == 2 and err.count("\n") == 1
    assert "no checkpoint at step 100" in err and "available: 200, 400" in err
    assert (
        sorted(p.name for p in (a / "videos").iterdir()) if (a / "videos").exists() else []
    ) == before


@pytest.mark.parametrize(
    "args, message",
    [
        (["--checkpoints", "200,soon"], "--checkpoints takes"),
        (["--grid"], "at least two runs"),
        (["B", "--checkpoints", "200"], "one RUN"),
        (["B"], "need --grid"),
        (["B", "--grid", "--frames"], "--frames"),
        (["B", "--grid", "--checkpoints", "200"], "choose one of"),
    ],
)
def test_bad_montage_input_exits_2(two_runs, args, message):
    a, b = two_runs
    code, _, err = redq("render", a, *[str(b) if x == "B" else x for x in args])
    assert code == 2 and message in err, err


def test_checkpoint_list_parsing():
    assert parse_checkpoint_list("20000, 60000,best,latest") == ["20000", "60000", "best", "latest"]
