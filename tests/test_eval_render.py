"""`redq eval`, `redq render` and `train --video-every`: outputs, reproducibility, Q bias, bad
input."""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import read_rows, redq

from redq_cli.analysis.q_bias import q_bias, soft_returns_to_go, usable_steps
from redq_cli.analysis.strip import (
    STRIP_PAD,
    caption_height,
    frame_strip,
    strip_caption,
    strip_indices,
)
from redq_cli.train.rollout import Episode
from redq_cli.train.video import Mp4Writer, record_training_video

# A tiny SAC run on Pendulum-v1 (200-step episodes, renders 500x500 at 30 fps).
TRAIN = [
    "--algo",
    "sac",
    "--steps",
    "400",
    "--start-steps",
    "300",
    "--batch-size",
    "64",
    "--hidden",
    "32,32",
    "--eval-every",
    "400",
    "--eval-episodes",
    "2",
    "--save-every",
    "200",
    "--threads",
    "1",
    "--quiet",
]
EXPID = "SAC_alphaauto"


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    redq("train", "Pendulum-v1", *TRAIN, "--runs-dir", runs, "--name", "plain", check=True)
    return runs / "plain"


def files_under(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


def decode(path: Path) -> tuple[list[np.ndarray], dict]:
    import imageio.v2 as iio

    reader = iio.get_reader(path, format="FFMPEG")
    try:
        return [np.asarray(f) for f in reader], reader.get_meta_data()
    finally:
        reader.close()


# --------------------------------------------------------------- eval


def test_eval_json_has_the_documented_fields_and_is_reproducible(pendulum_run):
    code, out, err = redq("eval", pendulum_run, "--episodes", "3", "--json")
    assert code == 0, err
    data = json.loads(out)  # exactly one JSON document on stdout
    for key in (
        "returns",
        "lengths",
        "mean_return",
        "std_return",
        "min_return",
        "max_return",
        "mean_length",
        "solved_share",
        "solve_threshold",
        "checkpoint",
        "step",
        "seed",
        "stochastic",
        "episodes",
    ):
        assert key in data, key
    assert len(data["returns"]) == 3 and data["lengths"] == [200, 200, 200]
    assert data["step"] == 400 and data["episodes"] == 3 and data["stochastic"] is False
    assert data["mean_return"] == pytest.approx(np.mean(data["returns"]))
    assert data["std_return"] == pytest.approx(np.std(data["returns"]))
    assert (
        data["solve_threshold"] is None and data["solved_share"] is None
    )  # Pendulum has no threshold
    again = json.loads(redq("eval", pendulum_run, "--episodes", "3", "--json")[1])
    assert again["returns"] == data["returns"]
    other_seed = json.loads(
        redq("eval", pendulum_run, "--episodes", "3", "--seed", "7", "--json")[1]
    )
    assert other_seed["returns"] != data["returns"]
    stochastic = [
        json.loads(redq("eval", pendulum_run, "--episodes", "2", "--stochastic", "--json")[1])
        for _ in range(2)
    ]
    assert stochastic[0]["returns"] == stochastic[1]["returns"] != data["returns"][:2]
    lines = (pendulum_run / "eval_results.jsonl").read_text().splitlines()
    assert len(lines) >= 5
    record = json.loads(
        lines[-5]
    )  # the first of this test's five (others may have evaluated this run before)
    assert record["returns"] == data["returns"] and record["checkpoint"] == "step-0000000400"
    assert "evaluated_at" in record


def test_eval_reproduces_the_training_evaluation(pendulum_run):
    """Default seeds are the training evaluations' seeds: the evals.csv row at step 400 comes
    back."""
    row = read_rows(pendulum_run / "evals.csv")[-1]
    data = json.loads(
        redq("eval", pendulum_run, "--episodes", "2", "--checkpoint", "400", "--json")[1]
    )
    assert int(row["step"]) == data["step"] == 400
    assert data["mean_return"] == pytest.approx(float(row["mean_return"]), rel=1e-6)


def test_eval_table_and_bias_through_the_console_script(pendulum_run):
    runs_dir = pendulum_run.parent
    proc = redq(
        "eval", "--runs-dir", runs_dir, "--episodes", "2", "--bias", "--max-steps", "50", "--json"
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert "most recently updated run" in proc.stderr and str(pendulum_run) in proc.stderr
    assert data["lengths"] == [50, 50] and data["max_steps"] == 50
    # Pendulum never terminates and 50 steps leave no pair with gamma^(T-t) <= 0.01: nothing to
    # measure.
    assert data["bias"]["pairs"] == 0 and data["bias"]["mean_normalised_bias"] is None
    assert data["bias"]["entropy_bonus"] is False and data["bias"]["gamma"] == 0.99
    table = redq("eval", pendulum_run, "--episodes", "2", "--max-steps", "20")
    assert table.returncode == 0, table.stderr
    assert "return mean ± std" in table.stdout and "step-0000000400" in table.stdout


# --------------------------------------------------------------- Q bias, by hand


def episode(rewards, log_probs, terminated, obs_ids=None) -> Episode:
    n = len(rewards)
    ids = range(n) if obs_ids is None else obs_ids
    return Episode(
        seed=0,
        ret=float(sum(rewards)),
        length=n,
        rewards=list(rewards),
        observations=[np.array([float(i)], dtype=np.float32) for i in ids],
        actions=[np.zeros(1, dtype=np.float32) for _ in range(n)],
        log_probs=list(log_probs),
        terminated=terminated,
    )


def stub_q(table: dict[float, float]):
    """Q looked up by the (one-dimensional) observation, so the test fixes Q_t exactly."""

    def q_fn(obs, act):
        assert obs.shape[0] == act.shape[0]
        return np.array([table[float(o[0])] for o in obs])

    return q_fn


def test_soft_return_to_go_by_hand():
    # gamma 0.9, alpha 0.5, r = 1, 2, 3, log pi = -1, -2, -3:
    # G2 = 3; G1 = 2 + 0.9 (3 + 1.5) = 6.05; G0 = 1 + 0.9 (6.05 + 1.0) = 7.345
    g = soft_returns_to_go(
        np.array([1.0, 2.0, 3.0]), np.array([-1.0, -2.0, -3.0]), gamma=0.9, alpha=0.5
    )
    assert g == pytest.approx([7.345, 6.05, 3.0])
    # without the entropy term: G1 = 2 + 0.9 * 3 = 4.7, G0 = 1 + 0.9 * 4.7 = 5.23
    assert soft_returns_to_go(np.array([1.0, 2.0, 3.0]), None, 0.9, 0.5) == pytest.approx(
        [5.23, 4.7, 3.0]
    )


def test_q_bias_on_a_hand_made_episode():
    ep = episode([1.0, 2.0, 3.0], [-1.0, -2.0, -3.0], terminated=True)
    stats = q_bias(
        [ep], stub_q({0.0: 8.0, 1.0: 6.0, 2.0: 2.0}), gamma=0.9, alpha=0.5, entropy_bonus=True
    )
    # G = 7.345, 6.05, 3; Q - G = 0.655, -0.05, -1.0; mean G = 16.395 / 3 = 5.465
    # mean(Q - G) = -0.395 / 3 = -0.131667; deviations 0.786667, 0.081667, -0.868333,
    # squares 0.618844 + 0.006669 + 0.754003 = 1.379517, / 3 = 0.459839, sqrt = 0.678115
    assert stats.pairs == 3 and stats.entropy_bonus
    assert stats.mean_return_to_go == pytest.approx(5.465)
    assert stats.mean_q == pytest.approx(16.0 / 3)
    assert stats.mean_normalised_bias == pytest.approx(-0.131667 / 5.465, abs=1e-5)
    assert stats.std_normalised_bias == pytest.approx(0.678115 / 5.465, abs=1e-5)


def test_q_bias_uses_only_the_early_steps_of_a_truncated_episode():
    # gamma 0.5: gamma^(T - t) <= 0.01 needs T - t >= 7 (0.5^7 = 0.0078, 0.5^6 = 0.0156); T = 10 ->
    # t = 0..3
    assert usable_steps(10, terminated=False, gamma=0.5).tolist() == [True] * 4 + [False] * 6
    assert usable_steps(3, terminated=True, gamma=0.5).all()
    truncated = episode([1.0] * 10, [0.0] * 10, terminated=False, obs_ids=range(10, 20))
    done = episode([2.0], [0.0], terminated=True, obs_ids=[30])
    q = {float(i): 1.0 for i in range(10, 20)} | {30.0: 3.0}
    stats = q_bias([truncated, done], stub_q(q), gamma=0.5, alpha=0.2, entropy_bonus=False)
    # truncated G_t (t = 0..3) = sum_{k<10-t} 0.5^k = 2 - 0.5^(9-t):
    # 1.998047, 1.996094, 1.992188, 1.984375
    # the terminated one-step episode: G = 2, Q = 3. Q - G over the 5 pairs, divided by |mean G|:
    g = np.array([1.998047, 1.996094, 1.992188, 1.984375, 2.0])
    bias = np.array([1.0, 1.0, 1.0, 1.0, 3.0]) - g
    assert stats.pairs == 5
    assert stats.mean_return_to_go == pytest.approx(g.mean(), abs=1e-6)
    assert stats.mean_normalised_bias == pytest.approx(bias.mean() / g.mean(), abs=1e-6)
    assert stats.std_normalised_bias == pytest.approx(bias.std() / g.mean(), abs=1e-6)
    empty = q_bias([truncated], stub_q(q), gamma=0.99, alpha=0.2, entropy_bonus=False)
    assert empty.pairs == 0 and empty.mean_normalised_bias is None and "459" in empty.note


# --------------------------------------------------------------- render


def test_render_mp4_decodes_to_the_episode(pendulum_run):
    code, out, err = redq("render", pendulum_run, "--max-steps", "30")
    assert code == 0, err
    path = pendulum_run / "videos" / f"{EXPID}-Pendulum-step400-ep0.mp4"
    assert "length 30" in out and "return" in out and str(path) in out
    frames, meta = decode(path)
    assert len(frames) == 31 and frames[0].shape == (500, 500, 3)  # the reset frame + one per step
    assert (
        meta["fps"] == pytest.approx(30)
        and meta["codec"] == "h264"
        and "yuv420p" in meta["pix_fmt"]
    )
    assert frames[0].std() > 0  # not a blank video
    first = path.read_bytes()
    code, out, _ = redq("render", pendulum_run, "--max-steps", "30", "--fps", "10")
    assert code == 0 and path.read_bytes() == first  # never overwritten: a suffixed name instead
    assert decode(path.with_name(path.stem + "-1.mp4"))[1]["fps"] == pytest.approx(10)


def test_render_strip_has_the_expected_size_and_a_caption(pendulum_run, tmp_path):
    out_png = tmp_path / "strip.png"
    code, out, err = redq(
        "render",
        pendulum_run,
        "--frames",
        "--strip-frames",
        "4",
        "--max-steps",
        "30",
        "--out",
        out_png,
    )
    assert code == 0, err
    from PIL import Image

    image = np.asarray(Image.open(out_png).convert("RGB"))
    w = h = 250  # 500 x 500 at --frame-scale 0.5
    width = 4 * w + 5 * STRIP_PAD
    assert image.shape == (caption_height(width, h) + h + 2 * STRIP_PAD, width, 3)
    band = image[: caption_height(width, h)]
    assert (band.sum(axis=2) < 200).sum() > 50  # dark caption text on the light band
    assert not (pendulum_run / "frames").exists() or not list((pendulum_run / "frames").iterdir())


def test_strip_caption_pixels_and_layout():
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (40, 60, 3), dtype=np.uint8) for _ in range(5)]
    with_caption = np.asarray(
        frame_strip(frames, "LunarLander-v3 EP880 X (0:00:03)", cols=3, scale=1.0)
    )
    without = np.asarray(frame_strip(frames, "", cols=3, scale=1.0))
    band = caption_height(3 * 60 + 4 * STRIP_PAD, 40)
    assert with_caption.shape == (band + 2 * 40 + 3 * STRIP_PAD, 3 * 60 + 4 * STRIP_PAD, 3)
    differs = np.any(with_caption != without, axis=2)
    assert (
        differs[:band].any() and not differs[band:].any()
    )  # the caption, and only the caption, differs
    assert (
        strip_caption("LunarLander-v3", 880, "REDQ_alpha0.05_N5_G5_M2", 150, 50)
        == "LunarLander-v3 EP880 REDQ_alpha0.05_N5_G5_M2 (0:00:03)"
    )
    assert (
        strip_indices(201, 8)[0] == 0
        and strip_indices(201, 8)[-1] == 200
        and len(strip_indices(201, 8)) == 8
    )
    assert strip_indices(3, 8) == [0, 1, 2]


def test_strip_caption_grows_with_the_strip_width():
    """A full-width strip gets larger type than a narrow one, up to a fifth of the frame height."""
    frame = np.full((200, 300, 3), 255, dtype=np.uint8)
    caption = "LunarLander-v3 EP880 REDQ_alpha0.05_N5_G5_M2 (0:00:03)"

    def text_rows(n_frames: int) -> tuple[int, int]:
        image = np.asarray(frame_strip([frame] * n_frames, caption, scale=1.0))
        band = image.shape[0] - 200 - 2 * STRIP_PAD
        dark = (image[:band].sum(axis=2) < 300).any(axis=1)
        return band, int(dark.sum())

    (band1, rows1), (band3, rows3), (band8, rows8) = text_rows(1), text_rows(3), text_rows(8)
    assert band1 < band3 < band8 and rows1 < rows3 < rows8  # band and glyphs both grow
    assert caption_height(100_000, 200) == caption_height(50_000, 200)  # capped by the frame height
    assert caption_height(100, 200) >= 2 * 12 * 3 // 4  # never below the minimum font


def test_lunar_lander_renders_600x400_without_a_display(tmp_path):
    runs = tmp_path / "runs"
    redq(
        "train",
        "lunar",
        "--algo",
        "sac",
        "--steps",
        "300",
        "--start-steps",
        "256",
        "--batch-size",
        "64",
        "--hidden",
        "32,32",
        "--eval-every",
        "0",
        "--save-every",
        "0",
        "--threads",
        "1",
        "--quiet",
        "--runs-dir",
        runs,
        "--name",
        "lunar",
        check=True,
    )
    proc = redq(
        "render",
        runs / "lunar",
        "--frames",
        "--video",
        "--max-steps",
        "20",
        "--strip-frames",
        "3",
        env={"DISPLAY": "", "SDL_VIDEODRIVER": ""},
    )
    assert proc.returncode == 0, proc.stderr
    frames, meta = decode(runs / "lunar" / "videos" / f"{EXPID}-LunarLander-step300-ep0.mp4")
    assert (
        len(frames) == 21 and frames[0].shape == (400, 600, 3) and meta["fps"] == pytest.approx(50)
    )
    from PIL import Image

    strip = Image.open(runs / "lunar" / "frames" / f"{EXPID}-LunarLander-step300-ep0.png")
    assert strip.size == (
        3 * 300 + 4 * STRIP_PAD,
        caption_height(3 * 300 + 4 * STRIP_PAD, 200) + 200 + 2 * STRIP_PAD,
    )


# --------------------------------------------------------------- bad input: exit 2, no partial file


def test_bad_input_exits_2_and_leaves_no_file(pendulum_run, tmp_path):
    before = files_under(pendulum_run)
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = redq("eval", "--runs-dir", empty)
    assert code == 2 and "no runs found" in err
    code, _, err = redq("render", empty)
    assert code == 2 and "not a run folder" in err
    code, _, err = redq("eval", pendulum_run, "--checkpoint", "12345")
    assert code == 2 and "no checkpoint at step 12345" in err and "400" in err
    code, _, err = redq("render", pendulum_run, "--checkpoint", "nope")
    assert code == 2 and "--checkpoint" in err
    blocker = tmp_path / "a-file"
    blocker.write_text("mine")
    code, _, err = redq("render", pendulum_run, "--out", blocker / "videos", "--max-steps", "5")
    assert code == 2 and "cannot create output folder" in err and blocker.read_text() == "mine"
    code, _, err = redq(
        "render", pendulum_run, "--out", blocker.with_suffix(".png"), "--max-steps", "5"
    )
    assert code == 2 and "--frames" in err  # a .png path for an mp4
    existing = tmp_path / "taken.mp4"
    existing.write_text("mine")
    code, _, err = redq("render", pendulum_run, "--out", existing, "--max-steps", "5")
    assert code == 2 and "exists" in err and existing.read_text() == "mine"
    assert files_under(pendulum_run) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "empty", "taken.mp4"]


def test_env_without_rgb_array_rendering_exits_2(pendulum_run, tmp_path):
    import gymnasium as gym
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    class NoPictures(PendulumEnv):
        metadata = {"render_modes": ["human"], "render_fps": 30}

    gym.register("NoPictures-v0", entry_point=NoPictures, max_episode_steps=200)
    run = tmp_path / "norender"
    shutil.copytree(pendulum_run, run)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(
        json.dumps({**config, "env": "NoPictures-v0", "env_id": "NoPictures-v0"})
    )
    before = files_under(run)
    code, _, err = redq("render", run)
    assert code == 2 and "cannot render off-screen" in err
    assert files_under(run) == before


def test_a_failed_encode_leaves_no_file(tmp_path):
    def frames():
        yield np.zeros((64, 64, 3), dtype=np.uint8)
        raise RuntimeError("policy blew up")

    with pytest.raises(RuntimeError):
        with Mp4Writer(tmp_path / "x.mp4", 30) as writer:
            for f in frames():
                writer.append(f)
    assert list(tmp_path.iterdir()) == []


def test_odd_frame_sizes_are_padded_to_even(tmp_path):
    path = tmp_path / "odd.mp4"
    with Mp4Writer(path, 25) as writer:
        for _ in range(3):
            writer.append(np.full((41, 63, 3), 100, dtype=np.uint8))
    frames, _ = decode(path)
    assert len(frames) == 3 and frames[0].shape == (42, 64, 3)


# --------------------------------------------------------------- train --video-every


@pytest.mark.slow  # encodes a 201-frame video
def test_training_video_consumes_no_random_numbers(tmp_path):
    from redq_cli.algo.config import resolve_config
    from redq_cli.algo.nets import TanhGaussianPolicy

    cfg = resolve_config(
        "sac", env="Pendulum-v1", env_id="Pendulum-v1", start_steps=256, steps=1000
    )
    policy = TanhGaussianPolicy(3, 1, (8,))
    torch_state, np_state, py_state = (
        torch.get_rng_state(),
        np.random.get_state(),
        random.getstate(),
    )
    path = record_training_video(tmp_path, cfg, policy, 1234, torch.device("cpu"))
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert (
        np.random.get_state()[1].tolist() == np_state[1].tolist() and random.getstate() == py_state
    )
    assert path == tmp_path / "videos" / f"{EXPID}-Pendulum-step1234-ep0.mp4"
    assert len(decode(path)[0]) == 201


@pytest.mark.slow  # 400 steps with two 201-frame videos
def test_train_with_video_every_writes_mp4s_and_changes_nothing_else(pendulum_run):
    runs = pendulum_run.parent
    redq(
        "train",
        "Pendulum-v1",
        *TRAIN,
        "--runs-dir",
        runs,
        "--name",
        "filmed",
        "--video-every",
        "200",
        check=True,
    )
    filmed = runs / "filmed"
    videos = sorted(p.name for p in (filmed / "videos").iterdir())
    assert videos == [f"{EXPID}-Pendulum-step200-ep0.mp4", f"{EXPID}-Pendulum-step400-ep0.mp4"]
    frames, _ = decode(filmed / "videos" / videos[1])
    assert len(frames) == 201 and frames[0].shape == (500, 500, 3)
    assert read_rows(filmed / "episodes.csv") == read_rows(pendulum_run / "episodes.csv")
    assert read_rows(filmed / "evals.csv") == read_rows(pendulum_run / "evals.csv")
    a = torch.load(filmed / "checkpoints" / "step-0000000400" / "state.pt", weights_only=True)
    b = torch.load(pendulum_run / "checkpoints" / "step-0000000400" / "state.pt", weights_only=True)
    for key, tensor in a["agent"]["policy"].items():
        assert torch.equal(tensor, b["agent"]["policy"][key]), key
    assert torch.equal(a["torch_rng"], b["torch_rng"])


def test_strip_frames_carry_their_step_and_time():
    """Each frame of a strip is labelled with its step in the episode and the time it shows."""
    import numpy as np

    from redq_cli.analysis.strip import frame_label, frame_strip

    frames = [np.full((120, 160, 3), 40 * k, dtype=np.uint8) for k in range(3)]
    plain = np.asarray(frame_strip(frames, "caption", cols=3, scale=1.0))
    labelled = np.asarray(
        frame_strip(
            frames, "caption", cols=3, scale=1.0, labels=[frame_label(k * 25, 50) for k in range(3)]
        )
    )
    assert frame_label(150, 50) == "t 150  3.0 s"
    differs = np.argwhere((plain != labelled).any(axis=2))
    assert differs.size, "no label drawn"
    # every label sits in the top-left quarter of its own frame
    top = differs[:, 0].min()
    assert all(((differs[:, 1] >= x) & (differs[:, 1] < x + 80)).any() for x in (4, 168, 332))
    assert differs[:, 0].max() < top + 60
