"""`redq train --track` and `redq resume`: Weights & Biases offline, read back from its own files.

The offline run's transaction log (<run>/wandb/offline-run-*/run-<id>.wandb) is read with wandb's
own protobuf Record; the framing around the records is a LevelDB-style log (recent wandb has no
Python reader for it). Every W&B setting and file of these tests stays under tmp_path.
"""

from __future__ import annotations

import csv
import json
import socket
import struct
import sys
from pathlib import Path

import pytest
from conftest import TINY, redq
from helpers import one_line_error

BLOCK = 32 * 1024  # the log's block size; a record's 7-byte header never straddles two blocks
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4
TRAIN = ["train", "Pendulum-v1", "--algo", "sac", "--seed", "2", "--eval-episodes", "1", *TINY]


def wandb_env(tmp_path: Path, **extra) -> dict:
    home = tmp_path / "wandb-home"
    return {
        "WANDB_MODE": "offline",
        "WANDB_CONFIG_DIR": str(home / "config"),
        "WANDB_CACHE_DIR": str(home / "cache"),
        "WANDB_DATA_DIR": str(home / "data"),
        "WANDB_ERROR_REPORTING": "false",
        "WANDB_DIR": None,
        "WANDB_API_KEY": None,
        "WANDB_PROJECT": None,
        "WANDB_ENTITY": None,
        "WANDB_RESUME": None,
        "WANDB_RUN_ID": None,
        **extra,
    }


def wandb_records(path: Path) -> list:
    """The protobuf records of one .wandb file, in order."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B", data[:7]
    records, pending, pos = [], b"", 7
    while pos + 7 <= len(data):
        if BLOCK - pos % BLOCK < 7:  # the tail of a block too short for a header is padding
            pos += BLOCK - pos % BLOCK
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        pending += data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind in (FULL, LAST):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            records.append(record)
            pending = b""
        elif kind not in (FIRST, MIDDLE):
            assert kind == 0 and length == 0, (path, pos, kind)  # zero padding
    return records


def offline_run(folder: Path) -> dict:
    """An offline run folder's run id, project, config and history rows (no wandb `_` keys)."""
    (log,) = folder.glob("run-*.wandb")
    found = {"history": []}
    for record in wandb_records(log):
        kind = record.WhichOneof("record_type")
        if kind == "run":
            found.update(
                id=record.run.run_id,
                project=record.run.project,
                name=record.run.display_name,
                config={u.key: json.loads(u.value_json) for u in record.run.config.update},
            )
        elif kind == "history":
            row = {
                "/".join(item.nested_key) or item.key: json.loads(item.value_json)
                for item in record.history.item
            }
            found["history"].append({k: v for k, v in row.items() if not k.startswith("_")})
    return found


def logged(history: list[dict], tag: str) -> list[tuple[int, float]]:
    return [(row["global_step"], row[tag]) for row in history if tag in row]


def offline_runs(wandb_dir: Path) -> list[Path]:
    return sorted(p for p in wandb_dir.glob("offline-run-*") if not p.is_symlink())


@pytest.mark.slow  # 1200 tiny SAC steps, one video, and wandb's service started twice
def test_track_logs_tensorboards_scalars_the_config_and_the_video_and_resume_continues(tmp_path):
    pytest.importorskip("wandb", reason="the [track] extra is not installed")
    pytest.importorskip("tensorboard", reason="the [tensorboard] extra is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs, env = tmp_path / "runs", wandb_env(tmp_path)
    redq(
        *TRAIN,
        "--steps",
        "1000",
        "--eval-every",
        "1000",
        "--video-every",
        "1000",
        "--runs-dir",
        runs,
        "--track",
        "--wandb-project-name",
        "redq-test",
        "--tensorboard",
        check=True,
        env=env,
    )
    run = runs / "SAC_alphaauto-Pendulum-s2"
    record = json.loads((run / "wandb.json").read_text())
    (first,) = offline_runs(run / "wandb")  # by default inside the run folder
    tracked = offline_run(first)
    assert (tracked["id"], tracked["project"], tracked["name"]) == (
        record["id"],
        "redq-test",
        run.name,
    )
    config = json.loads((run / "config.json").read_text())
    assert {k: tracked["config"][k] for k in ("algo", "seed", "steps", "critic_hidden")} == {
        "algo": "sac",
        "seed": 2,
        "steps": 1000,
        "critic_hidden": [32, 32],
    }
    assert tracked["config"]["experiment_id"] == config["experiment_id"]

    board = EventAccumulator(str(run / "tensorboard"))
    board.Reload()
    tags = set(board.Tags()["scalars"])
    assert {"train/episode_return", "eval/mean_return", "train/critic_loss", "train/alpha"} <= tags
    for tag in tags:  # the same scalars as TensorBoard, at the same steps
        expected = [(e.step, pytest.approx(e.value, rel=1e-6)) for e in board.Scalars(tag)]
        assert logged(tracked["history"], tag) == expected, tag
    (video,) = [row["eval/video/path"] for row in tracked["history"] if "eval/video/path" in row]
    (mp4,) = (run / "videos").glob("*step1000-ep0.mp4")
    assert (first / "files" / video).read_bytes() == mp4.read_bytes()

    # A plain resume continues the same W&B run (here through WANDB_DIR, elsewhere).
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**env, "WANDB_DIR": str(elsewhere)}
    redq("resume", run, "--steps", "1200", "--quiet", check=True, env=env)
    (second,) = offline_runs(elsewhere / "wandb")
    resumed = offline_run(second)
    assert resumed["id"] == record["id"] and resumed["project"] == "redq-test"
    assert resumed["config"]["steps"] == 1200
    with open(run / "episodes.csv") as fh:
        last = list(csv.DictReader(fh))[-1]
    assert logged(resumed["history"], "train/episode_return") == [
        (1200, pytest.approx(float(last["return"]), rel=1e-9))
    ]

    # --no-track: this session logs nowhere (the run is at its --steps: nothing to train).
    redq("resume", run, "--no-track", "--quiet", check=True, env=env)
    assert offline_runs(elsewhere / "wandb") == [second] and offline_runs(run / "wandb") == [first]


def test_without_the_package_track_warns_once_and_the_run_trains(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` fails as when not installed
    options = tmp_path / "options.toml"
    options.write_text('track = true\nwandb-project-name = "p"\n')  # --config knows the new keys
    code, out, err = redq(
        *TRAIN,
        "--steps",
        "50",
        "--eval-every",
        "0",
        "--save-every",
        "0",
        "--config",
        options,
        "--runs-dir",
        tmp_path / "runs",
        env=wandb_env(tmp_path),
    )
    assert code == 0, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("warning: W&B tracking (--track) needs the wandb package"), err
    run = tmp_path / "runs" / "SAC_alphaauto-Pendulum-s2"
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    assert not (run / "wandb.json").exists() and not (run / "wandb").exists()


@pytest.mark.slow  # waits out wandb's start-up timeout against a closed port
def test_a_failing_service_is_one_warning_and_the_run_trains(tmp_path):
    pytest.importorskip("wandb", reason="the [track] extra is not installed")
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = wandb_env(
        tmp_path,
        WANDB_MODE="online",
        WANDB_BASE_URL=f"http://127.0.0.1:{port}",
        WANDB_API_KEY="0" * 40,
        WANDB_INIT_TIMEOUT="5",
    )
    code, out, err = redq(
        *TRAIN,
        "--steps",
        "250",
        "--eval-every",
        "0",
        "--save-every",
        "0",
        "--track",
        "--runs-dir",
        tmp_path / "runs",
        env=env,
    )
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1, err
    assert warnings[0].startswith("warning: W&B tracking stopped (start:"), err
    assert "Traceback" not in err
    run = tmp_path / "runs" / "SAC_alphaauto-Pendulum-s2"
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    with open(run / "episodes.csv") as fh:
        assert [row["step"] for row in csv.DictReader(fh)] == ["200"]
    assert not (run / "wandb.json").exists()  # no W&B run to continue


@pytest.mark.parametrize(
    "args, message",
    [
        (["--wandb-project-name", "p"], "--wandb-project-name applies with --track only"),
        (
            ["--track", "--wandb-project-name", "a/b"],
            "--wandb-project-name 'a/b': give a non-empty",
        ),
        (["--track", "--wandb-entity", " "], "--wandb-entity ' ': give a non-empty name"),
    ],
)
def test_bad_wandb_names_are_one_line_errors(tmp_path, args, message):
    code, out, err = redq(*TRAIN, *args, "--runs-dir", tmp_path / "runs")
    one_line_error(code, err)
    assert message in err and not (tmp_path / "runs").exists()
