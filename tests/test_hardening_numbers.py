"""Numbers are numbers, and workers die with their sweep (issue 41 items 5 and 7).

Every test runs the real entry point (`redq(...)` in this process, or a subprocess where the test is
about a process) and fails without its mechanism: redq_cli/number_limits.py's check of every option,
the NaN policy refused (analysis/policy.py) and JSON written strictly (runs/durable.py json_text),
CSV rows with NaN, infinity or a time that goes back skipped and named (runs/csv_logs.py), sessions
that end before they start flagged, damaged or unwritable rate caches (sweep/estimate.py),
observations that are not numbers refused by the API's policy, `--config` from a pipe, and the
local sweep's workers stopped when the sweep is killed with SIGKILL (sweep/parent_lifeline.py).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, copy_run, redq
from helpers import one_line_error

from testkit.hostile import lab, poison_policy

EVAL = ["--episodes", "1", "--max-steps", "5"]
BIG = str(10**12)


@pytest.fixture
def run(small_run, tmp_path):
    return lab(small_run, tmp_path)[0]


def strict_json(text: str):
    """The document as a strict JSON reader (jq, JSON.parse) takes it: no NaN, no Infinity."""

    def refuse(name):
        raise AssertionError(f"{name} in JSON output")

    return json.loads(text, parse_constant=refuse)


# ---------------------------------------------------------------------------- options in range


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["plot", "RUN", "--points", BIG, "--json"], "--points must be at most 100000"),
        (["plot", "RUN", "--smooth", BIG, "--json"], "--smooth must be at most"),
        (["eval", "RUN", "--seed", "-5", *EVAL], "--seed must be in 0..2147483647"),
        (["eval", "RUN", "--seed", "1" + "0" * 30, *EVAL], "--seed must be in 0..2147483647"),
        (
            ["render", "RUN", "--frames", "--strip-frames", BIG, "--max-steps", "3"],
            "--strip-frames must be at most",
        ),
        (
            ["train", "Pendulum-v1", "--steps", "1" + "0" * 30, "--print-config"],
            "--steps is too large",
        ),
        (
            [
                "sweep",
                "--algo",
                "sac",
                "--seeds",
                "0",
                "--workers",
                BIG,
                "--dry-run",
                "--runs-dir",
                "RUNS",
            ],
            "--workers must be at most",
        ),
        (
            [
                "sweep",
                "--algo",
                "sac",
                "--seeds",
                "0",
                "--cpus-per-run",
                "nan",
                "--dry-run",
                "--runs-dir",
                "RUNS",
            ],
            "--cpus-per-run must be a finite number",
        ),
    ],
)
def test_a_number_option_out_of_range_is_refused_in_one_line(run, tmp_path, args, fragment):
    named = {"RUN": str(run), "RUNS": str(tmp_path / "sweeps")}
    out = ["--out", str(tmp_path / "c.png")] if args[0] == "plot" else []
    args = [named.get(a, a) for a in args] + out
    code, _, err = redq(*args)
    one_line_error(code, err)
    assert fragment in err


@pytest.mark.parametrize("command", ["eval", "render"])
def test_episodes_of_ten_to_the_twelve_are_refused_before_any_is_made(run, command):
    """Before: a list of 10**12 episode seeds was built (MemoryError, or all the machine's memory).
    In a child process with 3 GiB of address space, so the old code fails instead of swapping."""
    limit = "import resource; resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30)); "
    code = limit + "from redq_cli.__main__ import run; run()"
    argv = [sys.executable, "-c", code, command, str(run), "--episodes", BIG, "--max-steps", "1"]
    proc = subprocess.run(
        argv,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        env={**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", str(ROOT))},
    )
    one_line_error(proc.returncode, proc.stderr)
    assert "--episodes must be at most 100000" in proc.stderr


# ------------------------------------------------------------------------ a NaN policy, strict JSON


@pytest.mark.parametrize("json_out", [True, False])
def test_a_nan_policy_is_an_error_and_nothing_nan_is_written(run, json_out):
    """Before: "nan ± nan" with exit 0 and a NaN in eval_results.jsonl, which is not JSON."""
    poison_policy(run)
    code, out, err = redq("eval", run, *EVAL, *(["--json"] if json_out else []))
    assert code == 1, (code, out, err)
    assert "not numbers" in err and "Traceback" not in err, err
    assert "nan" not in out.lower()
    results = run / "eval_results.jsonl"
    assert not results.exists() or "NaN" not in results.read_text()


@pytest.mark.parametrize("observation", ["a string", {"obs": [0, 0, 1]}, [[0.0, 1.0, 2.0], [1.0]]])
def test_the_api_policy_refuses_an_observation_that_is_not_numbers(small_run, observation):
    """Before: a raw ValueError or TypeError from numpy."""
    from redq_cli import api
    from redq_cli.errors import ConfigError

    policy = api.load_policy(small_run)
    with pytest.raises(ConfigError, match="observations must be numbers"):
        policy(observation)


def rewrite_column(csv_path: Path, column: str, value: str, rows=None) -> None:
    lines = list(csv.reader(open(csv_path, newline="")))
    i = lines[0].index(column)
    for number, line in enumerate(lines[1:]):
        if rows is None or number in rows:
            line[i] = value
    with open(csv_path, "w", newline="") as fh:
        csv.writer(fh).writerows(lines)


@pytest.mark.parametrize("value", ["nan", "inf", "-Infinity"])
def test_a_return_that_is_not_finite_is_skipped_and_named(small_run, tmp_path, value):
    """Before: NaN cells in `ls` and the summary table, NaN in `ls --json`, a ValueError in
    `plot --json`."""
    runs = tmp_path / "runs"
    runs.mkdir()
    for name in ("a", "b"):
        copy_run(small_run, tmp_path / name).rename(runs / name)
    rewrite_column(runs / "a" / "evals.csv", "mean_return", value, rows={1})
    with open(runs / "a" / "episodes.csv", "a") as fh:  # a later episode that diverged
        fh.write(f"300,2,{value},100,2.5\n")
    code, out, err = redq("plot", runs, "--metric", "eval", "--json", "--out", tmp_path / "c.png")
    assert code == 0, err
    document = strict_json(out)
    assert document and f"mean_return {value} at step 300" in err
    assert str(runs / "a" / "evals.csv") in err
    code, out, err = redq("ls", runs, "--json")
    assert code == 0, err
    assert all(isinstance(row["last100"], float) for row in strict_json(out))
    code, out, err = redq("plot", runs, "--out", tmp_path / "d.png")
    assert code == 0 and "nan" not in out.lower() and "inf " not in out.lower(), out


# ------------------------------------------------------------------------ time that goes backwards


def test_training_time_that_goes_back_is_flagged_never_negative_hours(run):
    """Before: a CSV's time_s set back gave `train_hours: -5.0`."""
    status = json.loads((run / "status.json").read_text())
    status.pop("train_time_s")
    (run / "status.json").write_text(json.dumps(status))
    for name in ("episodes.csv", "evals.csv"):
        rewrite_column(run / name, "time_s", str(-5 * 3600.0))
    code, out, err = redq("ls", run.parent, "--json")
    assert code == 0, err
    (row,) = [r for r in strict_json(out) if r["name"] == "run"]
    assert row["train_hours"] is None or row["train_hours"] >= 0
    assert "goes back in time" in err


def test_a_session_that_ends_before_it_starts_is_flagged(run):
    """Before: counted as 0 h without a word."""
    status = json.loads((run / "status.json").read_text())
    status["sessions"][0]["ended_at"] = "2020-01-01T00:00:00Z"
    (run / "status.json").write_text(json.dumps(status))
    code, out, err = redq("ls", run.parent, "--json")
    assert code == 0, err
    (row,) = [r for r in strict_json(out) if r["name"] == "run"]
    assert row["wall_hours"] is None or row["wall_hours"] >= 0
    assert "clock was set back" in err and "session(s) 1" in err


# ------------------------------------------------------------------------ the estimate's rate cache

DRY = [
    "sweep",
    "--algo",
    "sac",
    "--env",
    "Pendulum-v1",
    "--seeds",
    "3",
    "--steps",
    "3000",
    "--name",
    "sw",
    "--workers",
    "1",
    "--threads",
    "1",
    "--dry-run",
]
FAKE_RATE = 123.0


@pytest.fixture
def probes(monkeypatch):
    """The estimate's timing probe (a child process of a few seconds) answered with FAKE_RATE;
    the list holds one entry per probe started."""
    from redq_cli.sweep import estimate

    started = []
    real = estimate.subprocess.run

    def fake(argv, *args, **kwargs):
        if len(argv) > 2 and argv[1] == "-c" and "rate_probe" in argv[2]:
            started.append(argv)
            answer = json.dumps({"env_steps_per_s": FAKE_RATE}) + "\n"
            return subprocess.CompletedProcess(argv, 0, answer, "")
        return real(argv, *args, **kwargs)

    monkeypatch.setattr(estimate.subprocess, "run", fake)
    return started


@pytest.mark.parametrize("damage", ["true", "Infinity", "1e-300", "-5", "NaN"])
def test_a_damaged_rate_in_the_cache_is_timed_again_not_used(tmp_path, probes, damage):
    """Before: a rate of `true` was 1 step/s, Infinity 0 h, 1e-300 some 10^296 hours."""
    code, out, err = redq(*DRY, "--runs-dir", tmp_path)
    assert code == 0 and len(probes) == 1, err
    cache = tmp_path / "sw" / "rates.json"
    text = cache.read_text()
    data = json.loads(text)
    (key,) = data["rates"]
    entry = json.dumps(data["rates"][key]["env_steps_per_s"])
    cache.write_text(text.replace(f'"env_steps_per_s": {entry}', f'"env_steps_per_s": {damage}'))
    code, out, err = redq(*DRY, "--runs-dir", tmp_path)
    assert code == 0, err
    assert len(probes) == 2, "the damaged cached rate was used"
    assert f"{FAKE_RATE:.1f} steps/s" in out


@pytest.mark.parametrize("how", ["folder", "read-only"])
def test_a_rate_cache_that_cannot_be_written_costs_only_the_cache(
    tmp_path, probes, monkeypatch, how
):
    """Before: IsADirectoryError or PermissionError (exit 1) instead of the estimate."""
    sweep = tmp_path / "sw"
    sweep.mkdir()
    if how == "folder":
        (sweep / "rates.json").mkdir()
    else:  # as root a mode of 0o555 does not stop a write: the refusal is injected at the write
        from redq_cli.runs import durable

        real = durable.write_bytes_durable

        def refused(path, data):
            if str(path).startswith(str(sweep)):
                raise PermissionError(13, "Permission denied", str(path))
            return real(path, data)

        monkeypatch.setattr(durable, "write_bytes_durable", refused)
    code, out, err = redq(*DRY, "--runs-dir", tmp_path)
    assert code == 0, err
    assert "cannot keep the measured rates" in (out + err) and f"{FAKE_RATE:.1f} steps/s" in out
    assert sorted(p.name for p in sweep.iterdir()) == (["rates.json"] if how == "folder" else [])


# ---------------------------------------------------------------------------- --config from a pipe


def test_config_from_a_process_substitution_is_read(tmp_path):
    """Before: `--config <(printf ...)` was refused because a pipe is not a regular file."""
    read_end, write_end = os.pipe()
    os.write(write_end, b"steps = 1234\n")
    os.close(write_end)
    try:
        code, out, err = redq(
            "train", "Pendulum-v1", "--config", f"/dev/fd/{read_end}", "--print-config"
        )
    finally:
        os.close(read_end)
    assert code == 0, err
    assert "steps = 1234" in out.splitlines()


def test_a_fifo_no_one_writes_is_still_refused_at_once(tmp_path):
    fifo = tmp_path / "opts.toml"
    os.mkfifo(fifo)
    start = time.monotonic()
    code, _, err = redq("train", "Pendulum-v1", "--config", fifo, "--print-config")
    one_line_error(code, err)
    assert "is a pipe" in err and time.monotonic() - start < 30


# ---------------------------------------------------------------------- workers die with the sweep


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie has stopped; only its parent's wait is missing


def _is_worker(pid: int) -> bool:
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


@pytest.mark.slow  # a `python -m redq_cli sweep` process and its two workers, kill -9
@pytest.mark.skipif(
    not Path("/proc/self/task").exists(), reason="finds the workers through /proc (Linux)"
)
def test_a_sweep_killed_with_sigkill_takes_its_workers_with_it(tmp_path):
    """Before: the workers went on training (and then waited for a next run for ever)."""
    args = [
        "sweep",
        "--algo",
        "sac",
        "--env",
        "Pendulum-v1",
        "--seeds",
        "0,1",
        "--steps",
        "100000",
        "--start-steps",
        "256",
        "--batch-size",
        "64",
        "--hidden",
        "32,32",
        "--eval-every",
        "0",
        "--save-every",
        "100000",
        "--name",
        "sw",
        "--workers",
        "2",
        "--threads",
        "1",
        "--no-estimate",
        "--runs-dir",
        str(tmp_path),
    ]
    sweep = subprocess.Popen(
        [sys.executable, "-m", "redq_cli", *args],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 240
        # the exact point: both workers are training (each run's status.json says so)
        while time.monotonic() < deadline:
            states = [
                json.loads(p.read_text()).get("state") if p.stat().st_size else None
                for p in tmp_path.glob("sw/*/status.json")
            ]
            if states.count("running") == 2:
                break
            assert sweep.poll() is None, "the sweep ended before its workers trained"
            time.sleep(0.5)
        else:
            pytest.fail("the workers did not start training in 240 s")
        workers = [pid for pid in _children(sweep.pid) if _is_worker(pid)]
        assert len(workers) == 2, workers
        sweep.send_signal(signal.SIGKILL)
        sweep.wait(timeout=30)
        deadline = time.monotonic() + 30  # a training worker saves a checkpoint first (SIGTERM)
        while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
            time.sleep(0.2)
        left = [pid for pid in workers if _alive(pid)]
        assert not left, f"workers {left} outlived their sweep"
    finally:
        if sweep.poll() is None:
            sweep.kill()
        for pid in workers:  # only the processes this test started
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


# ---------------------------------------------------------------------- left from the second pass

SWEEP_LIKE_SMALL_RUN = [
    "sweep",
    "--algo",
    "sac",
    "--env",
    "Pendulum-v1",
    "--seeds",
    "3",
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
]


def test_a_sweep_never_follows_a_run_entry_that_is_a_link(small_run, tmp_path):
    """Before: the sweep resumed the run the link led to, and the run outside changed."""
    from testkit.hostile import snapshot

    runs = tmp_path / "runs"
    code, out, err = redq(
        *SWEEP_LIKE_SMALL_RUN, "--steps", "400", "--dry-run", "--no-estimate", "--runs-dir", runs
    )
    assert code == 0, err
    (name,) = [line.split()[1] for line in out.splitlines() if line.strip().startswith("start ")]
    elsewhere = copy_run(small_run, tmp_path / "elsewhere")
    before = snapshot(elsewhere)
    (runs / "sw").mkdir(parents=True, exist_ok=True)
    (runs / "sw" / name).symlink_to(elsewhere, target_is_directory=True)
    code, out, err = redq(*SWEEP_LIKE_SMALL_RUN, "--steps", "400", "--runs-dir", runs)
    assert "Traceback" not in err and code in (0, 1, 2), err
    assert "symbolic link" in out + err
    assert snapshot(elsewhere) == before


def test_a_10000_run_dry_run_does_the_per_run_work_once(tmp_path, monkeypatch):
    """Before: 22 s for 10,000 runs, from 25 asdict() calls and one get_type_hints() per run.
    Counted, not timed: each run's config is turned into JSON at most twice, its field types
    resolved a bounded number of times in all."""
    import typing

    from redq_cli.algo.config import RunConfig

    calls = {"to_json": 0, "hints": 0}
    to_json, hints = RunConfig.to_json, typing.get_type_hints

    def counted_to_json(self, *args, **kwargs):
        calls["to_json"] += 1
        return to_json(self, *args, **kwargs)

    def counted_hints(*args, **kwargs):
        calls["hints"] += 1
        return hints(*args, **kwargs)

    monkeypatch.setattr(RunConfig, "to_json", counted_to_json)
    monkeypatch.setattr(typing, "get_type_hints", counted_hints)
    runs = 1000
    code, out, err = redq(
        "sweep",
        "--algo",
        "sac",
        "--env",
        "Pendulum-v1",
        "--seeds",
        f"0-{runs - 1}",
        "--steps",
        "300",
        "--dry-run",
        "--no-estimate",
        "--runs-dir",
        tmp_path,
    )
    assert code == 0, err
    assert out.count(" start ") >= runs
    assert calls["to_json"] <= 2 * runs and calls["hints"] <= 50, calls


# ---------------------------------------------------------------------- pages made, then published


def _files_under(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize("damage", ["stray", "damaged status.json"])
def test_make_study_replaces_nothing_when_anything_fails(tmp_path, damage):
    """Before: a stray or damaged record made make-study.sh empty the committed chapters.md (its
    output was the shell's `> chapters.md`, truncated before the command that failed). On a copy of
    docs/results, never in place."""
    import shutil

    copy = shutil.copytree(ROOT / "docs" / "results", tmp_path / "results", symlinks=True)
    runs = copy / "lunar" / "runs"
    if damage == "stray":
        (runs / "stray").mkdir()
        (runs / "stray" / "notes.txt").write_text("not a record\n")
    else:
        first = sorted(p for p in runs.iterdir() if p.is_dir())[0]
        (first / "status.json").write_text("[1, 2")
    before = _files_under(copy)
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    made = subprocess.run(
        ["bash", str(ROOT / "study" / "make-study.sh"), "lunar", "--results", str(copy)],
        capture_output=True,
        text=True,
        env={**os.environ, "PATH": path},
        timeout=900,
    )
    assert made.returncode != 0, made.stderr[-2000:]
    assert "Traceback" not in made.stderr
    after = _files_under(copy)
    changed = sorted(
        name
        for name in set(before) | set(after)
        if before.get(name) != after.get(name) and not name.startswith("lunar/runs/")
    )
    assert changed == [], changed
    assert not list((copy / "lunar").glob(".make-study-*")), "a stage folder was left behind"
