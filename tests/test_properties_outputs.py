"""Property-based attacks on the folders and files the second pass contains (hypothesis;
docs/reliability.md, second pass).

The first suite (tests/test_properties.py) damages a run's checkpoints and records; this one damages
what commands write beside them: `videos/`, `frames/`, `tensorboard/` and `eval_results.jsonl` of a
run, a sweep's `logs/` and `.discarded/`, and the records `redq records save` writes, with links
(to a folder or file outside, dangling, to /dev/null), FIFOs and a file where a folder should be or
the other way round. Each example runs the command that writes there through the CLI's real entry
point and asserts the promise of docs/reliability.md: exit 0, 1 (an output that cannot be written)
or 2, at most one `error:` line, no traceback, and an `outside/` folder beside the run
byte-identical with not one file in it opened, listed, renamed or deleted. A last property gives the
Python API generated arguments on a real run: a result, or ConfigError / RunError, never another
exception.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is in the [test] extra")
from conftest import redq  # noqa: E402
from hypothesis import assume, given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from strategies import JSON, SCALARS, fast, tiers  # noqa: E402

from testkit.hostile import lab, snapshot, watching  # noqa: E402

# How a path the tool writes is replaced: (name, function(path, outside)).
DAMAGE = {
    "link to a folder outside": lambda path, out: path.symlink_to(out, target_is_directory=True),
    "link to a file outside": lambda path, out: path.symlink_to(out / "notes.txt"),
    "dangling link outside": lambda path, out: path.symlink_to(out / "not-there"),
    "link to /dev/null": lambda path, out: path.symlink_to("/dev/null"),
    "FIFO": lambda path, out: os.mkfifo(path),
    "a file": lambda path, out: path.write_text("a file of the user's\n"),
    "a folder": lambda path, out: path.mkdir(),
}


def replace(path: Path, how: str, outside: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
    DAMAGE[how](path, outside)


def one_answer(code: int, out: str, err: str, context: str) -> None:
    assert code in (0, 1, 2), context
    assert "Traceback" not in out + err, context
    if code:
        assert len([line for line in err.splitlines() if line.startswith("error:")]) == 1, context


def tensorboard_session(run: Path) -> tuple[int, str, str]:
    """What a training session with TensorBoard does first (train/tracking.py, run_started: open
    <run>/tensorboard/), answered as the CLI answers: exit 0, or 2 with the one-line refusal.
    (`resume` has no --tensorboard, and a sweep resuming the run costs a worker process per
    example.)"""
    from redq_cli.algo.config import RunConfig
    from redq_cli.errors import RunError
    from redq_cli.runs.reading import read_run_config
    from redq_cli.train.tracking import TensorBoardEvents

    events = TensorBoardEvents()
    try:
        cfg: RunConfig = read_run_config(run)
        events.run_started(run, cfg, 300)
    except RunError as exc:
        return 2, "", f"error: {exc}\n"
    finally:
        events.close()
    return 0, "", ""


# The path of a run each command writes, and that command (cheap: a 3-step episode).
RUN_OUTPUTS = {
    "eval_results.jsonl": ["eval", "{run}", "--episodes", "1", "--max-steps", "3"],
    "videos": ["render", "{run}", "--max-steps", "3"],
    "frames": ["render", "{run}", "--frames", "--strip-frames", "2", "--max-steps", "3"],
    "tensorboard": tensorboard_session,
}


@tiers(many=40, few=4)
def test_damaged_output_paths_of_a_run_are_refused_or_used_and_never_lead_outside(
    small_run, examples
):
    @fast(examples)
    @given(target=st.sampled_from(sorted(RUN_OUTPUTS)), how=st.sampled_from(sorted(DAMAGE)))
    def prop(target, how):
        with tempfile.TemporaryDirectory() as tmp:
            run, outside = lab(small_run, Path(tmp))
            before = snapshot(outside)
            replace(run / target, how, outside)
            command = RUN_OUTPUTS[target]
            args = [target] if callable(command) else [a.format(run=run) for a in command]
            with watching(outside) as touches:
                code, out, err = command(run) if callable(command) else redq(*args)
            context = f"{target} as {how}, then {' '.join(args)}: exit {code}\n{out}\n{err}"
            one_answer(code, out, err, context)
            assert not touches, f"{context}\nreached outside: {touches}"
            assert snapshot(outside) == before, context
            if how.startswith(("link", "dangling")):
                assert (run / target).is_symlink() and os.readlink(run / target) != "", (
                    context
                )  # left as it was

    prop()


@tiers(many=60, few=8)
def test_a_sweeps_folders_are_inside_it_or_refused(tmp_path, examples):
    """`RunPaths(sweep).folder(...)`, the one rule a sweep's logs/ and .discarded/ (and a run's
    videos/, frames/, tensorboard/) are made by: under any damage, a real folder inside, or a
    one-line refusal."""
    from redq_cli.errors import CheckpointCorrupt, RunError
    from redq_cli.runs.paths import RunPaths, open_inside

    @fast(examples)
    @given(
        name=st.sampled_from(["logs", ".discarded", "videos", "tensorboard"]),
        how=st.sampled_from(sorted(DAMAGE)),
        deeper=st.booleans(),
    )
    def prop(name, how, deeper):
        with tempfile.TemporaryDirectory() as tmp:
            sweep, outside = Path(tmp) / "sweep", Path(tmp) / "outside"
            sweep.mkdir()
            outside.mkdir()
            (outside / "notes.txt").write_text("mine\n")
            before = snapshot(outside)
            if deeper:  # the folder is real, one file in it is damaged (a sweep's log of one run)
                (sweep / name).mkdir()
                replace(sweep / name / "run.log", how, outside)
            else:
                replace(sweep / name, how, outside)
            with watching(outside) as touches:
                try:
                    folder = RunPaths(sweep).folder(name)
                    with open_inside(sweep, f"{name}/run.log", "ab") as fh:
                        fh.write(b"a line\n")
                except (RunError, CheckpointCorrupt) as exc:
                    assert "\n" not in str(exc)
                else:
                    assert folder.is_dir() and not folder.is_symlink()
                    assert os.path.realpath(folder).startswith(os.path.realpath(sweep) + os.sep)
            assert not touches and snapshot(outside) == before, (name, how, deeper, touches)

    prop()


RECORD_FILES = [
    "config.json",
    "episodes.csv",
    "evals.csv",
    "status.json",
    "policy.json",
    "policy.pt",
]


@tiers(many=30, few=4)
def test_a_damaged_record_restores_whole_or_not_at_all(small_run, examples):
    """`redq records restore` of a record with one file or the record itself damaged: exit 0 with
    every file a plain copy, or a one-line refusal that leaves no half-restored run folder
    behind."""
    from helpers import a_sweep, sweep_name

    with tempfile.TemporaryDirectory() as tmp:
        kept = Path(tmp) / "kept"
        assert (
            redq(
                "records", "save", a_sweep(small_run, Path(tmp), unfinished=False), "--to", kept
            ).returncode
            == 0
        )
        name = sweep_name(small_run)

        @fast(examples)
        @given(target=st.sampled_from(["", *RECORD_FILES]), how=st.sampled_from(sorted(DAMAGE)))
        def prop(target, how):
            with tempfile.TemporaryDirectory() as tmp:
                records, outside, fresh = (
                    Path(tmp) / "kept",
                    Path(tmp) / "outside",
                    Path(tmp) / "fresh",
                )
                shutil.copytree(kept, records, symlinks=True)
                outside.mkdir()
                (outside / "notes.txt").write_text("mine\n")
                before = snapshot(outside)
                replace(records / name / target if target else records / name, how, outside)
                with watching(outside) as touches:
                    code, out, err = redq("records", "restore", records, "--to", fresh)
                context = f"{target or 'the record'} as {how}: exit {code}\n{out}\n{err}"
                one_answer(code, out, err, context)
                assert not touches and snapshot(outside) == before, context
                restored = fresh / name
                if code == 0 and restored.exists():
                    for file in restored.rglob("*"):
                        assert not file.is_symlink() and (file.is_dir() or file.is_file()), context
                if code:
                    assert not restored.exists(), f"{context}\na half-restored folder was left"

        prop()


@tiers(many=60, few=8)
def test_the_api_on_a_real_run_answers_any_argument_with_a_result_or_a_config_or_run_error(
    small_run, examples
):
    from redq_cli import api

    cheap = {"episodes": 1, "max_steps": 1}
    calls = {
        "evaluate": lambda run, arg, value: api.evaluate(run, **{**cheap, arg: value}),
        "load_policy": lambda run, arg, value: api.load_policy(run, **{arg: value}),
        "load_runs": lambda run, arg, value: api.load_runs(
            value if arg == "paths" else run, **({} if arg == "paths" else {arg: value})
        ),
        "load_curves": lambda run, arg, value: api.load_curves(run, **{arg: value}),
    }
    arguments = {
        "evaluate": ["checkpoint", "episodes", "seed", "stochastic", "bias", "max_steps", "record"],
        "load_policy": ["checkpoint", "device"],
        "load_runs": ["paths", "keep_damaged"],
        "load_curves": ["metric", "x_axis", "smooth"],
    }

    @fast(examples)
    @given(call=st.sampled_from(sorted(calls)), data=st.data())
    def prop(call, data):
        arg = data.draw(st.sampled_from(arguments[call]))
        value = data.draw(
            JSON | SCALARS | st.sampled_from(["latest", "best", "100", "²", "cuda", "../x"])
        )
        assume(
            not (arg in ("episodes", "max_steps") and isinstance(value, int) and value > 3)
        )  # valid, but slow
        texts = [value] if isinstance(value, str) else value if isinstance(value, list) else []
        assume(
            not any(isinstance(t, str) and t.startswith(("/", "~")) for t in texts)
        )  # no search of this machine
        with tempfile.TemporaryDirectory() as tmp:
            run, _ = lab(small_run, Path(tmp))
            here = os.getcwd()
            os.chdir(tmp)  # relative paths name folders of the example's own
            try:
                calls[call](run, arg, value)
            except (api.ConfigError, api.RunError) as exc:
                assert str(exc) and "\n" not in str(exc).strip(), exc
            finally:
                os.chdir(here)

    prop()
