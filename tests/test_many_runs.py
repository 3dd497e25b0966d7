"""Commands over many runs go on past a bad one, name it, and exit 1 at the end (issue 41 item 4).

Each test runs one command through `redq`'s real entry point on a folder holding a healthy run and a
bad one, and checks the three parts of the rule (docs/reliability.md): the healthy run's output is
all there (its row, figures, summary, record or plan), the bad run is named on stderr, and the
command ends with exit 1 and one `error:` line naming every bad run (errors.py bad_runs_exit). Also
here: JSON the tool writes holds no NaN or Infinity, checked through training with forced NaN and
infinite scalars (a checkpoint's meta.json kept them as NaN before).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from conftest import copy_run, redq
from helpers import a_sweep, sweep_name


def went_on_past(ran, bad: list[str], total: int) -> None:
    """Exit 1 at the end, one `error:` line on stderr naming each bad run, no traceback."""
    assert ran.returncode == 1, ran
    assert "Traceback" not in ran.stdout + ran.stderr, ran
    errors = [line for line in ran.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and f"{len(bad)} of {total} " in errors[0], ran  # runs or records
    assert all(name in errors[0] for name in bad), ran
    assert ran.stderr.splitlines()[-1] == errors[0], ran  # at the end, after the healthy work


def strict_json(text: str):
    """As a strict reader (jq, JSON.parse) takes it: NaN and Infinity are not JSON."""

    def refuse(name):
        raise AssertionError(f"{name} in JSON written by the tool")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def two_runs(small_run, tmp_path) -> tuple[Path, Path, Path]:
    """(folder of runs, a healthy finished run, a run whose config.json is not JSON)."""
    good = copy_run(small_run, tmp_path)
    bad = shutil.copytree(small_run, good.parent / "bad", symlinks=True)
    (bad / "config.json").write_text('{"seed": 3')
    return good.parent, good, bad


def test_ls_lists_every_run_names_the_damaged_one_and_exits_1(two_runs):
    """Before: exit 0, the damaged run only a row among the others."""
    runs, good, bad = two_runs
    listed = redq("ls", runs, "--json")
    went_on_past(listed, [str(bad)], 2)
    rows = {row["name"]: row for row in strict_json(listed.stdout)}
    assert rows[good.name]["status"] == "finished" and rows[good.name]["step"] == 300
    assert rows["bad"]["status"] == "damaged" and "not valid JSON" in rows["bad"]["error"]
    assert f"warning: damaged run {bad}: " in listed.stderr
    table = redq("ls", runs)
    went_on_past(table, [str(bad)], 2)
    assert good.name in table.stdout and "300/300" in table.stdout and "damaged" in table.stdout


def test_plot_draws_the_healthy_runs_names_the_damaged_one_and_exits_1(two_runs, tmp_path):
    """Before: exit 0 after a warning, so a script took the figures for the whole folder's."""
    runs, good, bad = two_runs
    out = tmp_path / "figures" / "curves.png"
    plotted = redq("plot", runs, "--out", out, "--json")
    went_on_past(plotted, [str(bad)], 2)
    document = strict_json(plotted.stdout)
    assert [(row["n"], row["runs"]) for row in document["configurations"]] == [(1, [good.name])]
    for figure in (out, out.with_name("curves-hours.png"), out.with_name("curves-time.png")):
        assert figure.is_file() and figure.stat().st_size > 0, figure
    assert f"warning: skipping damaged run {bad}: " in plotted.stderr


def test_plot_of_damaged_runs_only_is_one_line_exit_2(two_runs, tmp_path):
    runs, good, bad = two_runs
    shutil.rmtree(good)
    plotted = redq("plot", runs, "--out", tmp_path / "c.png")
    assert plotted.returncode == 2 and not (tmp_path / "c.png").exists(), plotted
    assert plotted.stderr.splitlines()[-1] == (
        f"error: nothing to plot under {runs}: every run found is damaged (named above)"
    )


def test_records_save_and_restore_go_on_past_a_bad_run_and_name_it(small_run, tmp_path):
    sweep, kept = a_sweep(small_run, tmp_path, unfinished=False), tmp_path / "kept"
    shutil.copytree(small_run, sweep / "other", symlinks=True)  # a second finished run
    bad = shutil.copytree(small_run, sweep / "0-bad", symlinks=True)
    (bad / "config.json").write_text('{"env_id": 5')
    saved = redq("records", "save", sweep, "--to", kept)
    went_on_past(saved, ["0-bad"], 3)
    assert sorted(p.name for p in kept.iterdir() if not p.name.startswith(".")) == sorted(
        [sweep_name(small_run), "other"]
    )
    (kept / "other" / "episodes.csv").unlink()  # an incomplete record
    restored = redq("records", "restore", kept, "--to", tmp_path / "fresh")
    went_on_past(restored, ["other"], 2)
    assert "refused other" in restored.stdout and "episodes.csv" in restored.stdout
    fresh = tmp_path / "fresh" / sweep_name(small_run)
    assert (fresh / "episodes.csv").read_bytes() == (small_run / "episodes.csv").read_bytes()
    assert not (tmp_path / "fresh" / "other").exists()


SWEEP = [
    "sweep",
    "--algo",
    "sac",
    "--env",
    "Pendulum-v1",
    "--seeds",
    "3-4",
    "--steps",
    "300",
    "--start-steps",
    "256",
    "--batch-size",
    "64",
    "--hidden",
    "32,32",
    "--save-every",
    "100",
    "--eval-every",
    "150",
    "--eval-episodes",
    "1",
    "--keep",
    "5",
    "--name",
    "sw",
    "--workers",
    "1",
    "--threads",
    "1",
    "--no-estimate",
]


def test_sweep_and_its_dry_run_leave_a_damaged_run_alone_name_it_and_exit_1(small_run, tmp_path):
    """The finished seed is skipped (no worker starts), the damaged one left alone: the dry run
    exited 0 before, the sweep named it only on stdout."""
    runs = tmp_path / "runs"
    planned = redq(*SWEEP, "--dry-run", "--runs-dir", runs)
    assert planned.returncode == 0, planned
    names = sorted(
        line.split()[1] for line in planned.stdout.splitlines() if line.strip().startswith("start ")
    )
    assert len(names) == 2 and names[0].endswith("-s3"), names
    shutil.copytree(small_run, runs / "sw" / names[0], symlinks=True)
    damaged = shutil.copytree(small_run, runs / "sw" / names[1], symlinks=True)
    (damaged / "config.json").write_text("[]")
    before = {p: p.read_bytes() for p in damaged.rglob("*") if p.is_file() and not p.is_symlink()}
    dry = redq(*SWEEP, "--dry-run", "--runs-dir", runs)
    went_on_past(dry, [names[1]], 2)
    assert f"skip     {names[0]}" in dry.stdout and f"damaged  {names[1]}" in dry.stdout
    swept = redq(*SWEEP, "--runs-dir", runs)
    went_on_past(swept, [names[1]], 2)
    assert f"leaving damaged run {damaged} alone" in swept.stderr
    runs_in_manifest = strict_json((runs / "sw" / "manifest.json").read_text())["runs"]
    assert {r["name"]: r["status"] for r in runs_in_manifest} == {
        names[0]: "finished",
        names[1]: "damaged",
    }
    assert {
        p: p.read_bytes() for p in damaged.rglob("*") if p.is_file() and not p.is_symlink()
    } == before


# ------------------------------------------------------------------ JSON holds no NaN or Infinity


def test_a_nan_scalar_in_training_leaves_every_json_file_valid_and_resumable(
    small_run, tmp_path, monkeypatch
):
    """Before: meta.json held `"critic_loss": NaN` (json.dumps' default), which jq and JSON.parse
    refuse. Now null, read back as NaN, so the checkpoint still resumes."""
    from redq_cli.train.trainer import Trainer

    collect = Trainer.collect_scalars

    def diverged(self):
        values = collect(self)
        values.update({key: math.nan for key in values}, steps_per_s=math.inf)
        self.latest_scalars = values
        return values

    monkeypatch.setattr(Trainer, "collect_scalars", diverged)
    run = copy_run(small_run, tmp_path)
    resumed = redq("resume", run, "--steps", "400", "--quiet")
    assert resumed.returncode == 0, resumed
    meta = run / "checkpoints" / "step-0000000400" / "meta.json"
    scalars = strict_json(meta.read_text())["latest_scalars"]
    assert scalars and all(value is None for value in scalars.values()), scalars
    for file in [*run.glob("*.json"), *run.glob("checkpoints/step-*/meta.json")]:
        strict_json(file.read_text())
    monkeypatch.setattr(Trainer, "collect_scalars", collect)
    again = redq("resume", run, "--steps", "500", "--quiet")
    assert again.returncode == 0 and "corrupt" not in again.stdout + again.stderr, again
    assert not list((run / "checkpoints").glob("corrupt-*"))
    assert strict_json(meta.read_text())["step"] == 400


def test_the_record_writer_keeps_non_finite_numbers_as_null(tmp_path):
    """json_text(refuse=False), which meta.json, status.json and record.json are written through."""
    from redq_cli.runs.durable import json_text

    meta = {
        "latest_scalars": {"loss": math.nan, "q": -math.inf},
        "best_eval": math.inf,
        "recent_returns": [1.0, math.nan],
        "step": 3,
    }
    assert strict_json(json_text(meta, tmp_path / "meta.json", indent=1, refuse=False)) == {
        "latest_scalars": {"loss": None, "q": None},
        "best_eval": None,
        "recent_returns": [1.0, None],
        "step": 3,
    }
