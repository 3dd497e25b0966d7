"""Property-based attacks on a run folder and on command lines (hypothesis).

Each example damages a fresh copy of one small real run (its config.json,
the newest checkpoint's meta.json, the pointers, the segment list, the CSV
logs) or builds a `redq train` command line from generated values, runs a
command through the CLI's real entry point and asserts what docs/reliability.md
promises: exit 0 (possibly with the documented fallback warning) or exit 2
with one line, never a traceback, and an `outside/` folder beside the run
(holding a foreign checkpoint and a foreign buffer segment with valid names)
byte-identical before and after, with not one file in it opened, listed,
renamed or deleted by the command (Python audit events, testkit/hostile.py).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is in the [test] extra")
from conftest import redq  # noqa: E402
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from strategies import JSON, SCALARS, fast, tiers  # noqa: E402

from testkit.hostile import lab, latest_checkpoint, snapshot, watching  # noqa: E402

PATHS = st.sampled_from(
    [
        "../../../outside/ckpt/step-0000000100",
        "OUTSIDE/ckpt/step-0000000100",
        "../outside",
        "/",
        "/etc/passwd",
        "step-0000000100",
        "step-0000000200",
        "step-0000000300/../../../../outside/notes.txt",
        "step-0000000200\n",
        "step-9999999999",
        "step-1",
        ".",
        "OUTSIDE",
        "",
    ]
) | st.text(max_size=24)
SEGMENT_NAMES = st.sampled_from(
    [
        "../../../../outside/SEGMENT",
        "OUTSIDE/SEGMENT",
        "SEGMENT",
        "seg-000000000000-000000000300-abcdef.npz",
        "seg-000000000000-000000000300-abcdef.npz/../../x",
        "buffer/../SEGMENT",
    ]
) | st.text(max_size=40)


def _set(path: Path, key: str, value) -> None:
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError):
        data = {}
    if not isinstance(data, dict):
        data = {}
    if value is _DELETE:
        data.pop(key, None)
    else:
        data[key] = value
    path.write_text(json.dumps(data, allow_nan=True))


_DELETE = object()
CONFIG_KEYS = st.sampled_from(
    [
        "env_id",
        "env_kwargs",
        "algo",
        "n_critics",
        "m_subset",
        "utd",
        "alpha",
        "hidden",
        "critic_hidden",
        "lr",
        "batch_size",
        "buffer_size",
        "steps",
        "seed",
        "start_steps",
        "keep",
        "device",
        "threads",
        "precision",
        "compile",
        "experiment_id",
    ]
) | st.text(max_size=8)
META_KEYS = st.sampled_from(
    [
        "format_version",
        "step",
        "episode",
        "updates",
        "train_time_s",
        "best_eval",
        "recent_returns",
        "numpy_rng",
        "python_rng",
        "partial_episode",
        "config",
        "buffer_added",
        "buffer_segments",
        "sha256",
        "latest_scalars",
    ]
) | st.text(max_size=8)


KINDS = (
    "config key",
    "config file",
    "meta key",
    "meta file",
    "pointer",
    "pointer link",
    "segments",
    "csv",
    "status",
)


@st.composite
def damage(draw, kinds=KINDS):
    """One mutation of a run folder, as (description, function(run, outside))."""
    kind = draw(st.sampled_from(kinds))
    value = draw(JSON | st.just(_DELETE))
    if kind == "config key":
        key = draw(CONFIG_KEYS)
        return f"config.json[{key!r}] = {value!r}", lambda run, out: _set(
            run / "config.json", key, value
        )
    if kind == "config file":
        raw = draw(st.binary(max_size=40) | JSON.map(lambda v: json.dumps(v).encode()))
        return f"config.json = {raw!r}", lambda run, out: (run / "config.json").write_bytes(raw)
    if kind == "meta key":
        key = draw(META_KEYS)
        return f"meta.json[{key!r}] = {value!r}", lambda run, out: _set(
            latest_checkpoint(run) / "meta.json", key, value
        )
    if kind == "meta file":
        raw = draw(st.binary(max_size=40) | JSON.map(lambda v: json.dumps(v).encode()))
        return f"meta.json = {raw!r}", lambda run, out: (
            latest_checkpoint(run) / "meta.json"
        ).write_bytes(raw)
    if kind in ("pointer", "pointer link"):
        which, target = draw(st.sampled_from(["latest", "best"])), draw(PATHS)

        def point(run, out):
            file = run / "checkpoints" / which
            resolved = target.replace("OUTSIDE", str(out))
            if kind == "pointer":
                file.write_text(resolved)
            else:
                file.unlink(missing_ok=True)
                file.symlink_to(resolved or ".")

        return f"{kind} {which} -> {target!r}", point
    if (
        kind == "segments"
    ):  # replace one entry of the list (the foreign segment covers the first) or all of it
        names, where = (
            draw(st.lists(SEGMENT_NAMES, min_size=1, max_size=3)),
            draw(st.sampled_from([0, 1, "all"])),
        )

        def segments(run, out):
            foreign = next(p.name for p in out.iterdir() if p.suffix == ".npz")
            names_here = [n.replace("SEGMENT", foreign).replace("OUTSIDE", str(out)) for n in names]
            meta = json.loads((latest_checkpoint(run) / "meta.json").read_text())
            listed = names_here if where == "all" else [*meta["buffer_segments"]]
            if where != "all":
                listed[where] = names_here[0]
            _set(latest_checkpoint(run) / "meta.json", "buffer_segments", listed)

        return f"buffer_segments[{where}] = {names!r}", segments
    if kind == "status":
        return f"status.json[state] = {value!r}", lambda run, out: _set(
            run / "status.json", "state", value
        )
    raw = draw(st.binary(max_size=60))
    return f"episodes.csv += {raw!r}", lambda run, out: open(run / "episodes.csv", "ab").write(raw)


COMMANDS = {
    "eval": lambda run: ["eval", run, "--episodes", "1", "--max-steps", "3", "--json"],
    "eval best": lambda run: [
        "eval",
        run,
        "--checkpoint",
        "best",
        "--episodes",
        "1",
        "--max-steps",
        "3",
    ],
    "ls": lambda run: ["ls", run.parent, "--json"],
    "render": lambda run: ["render", run, "--frames", "--strip-frames", "2", "--max-steps", "3"],
}


def attack(template: Path, mutation, command) -> None:
    description, apply = mutation
    with tempfile.TemporaryDirectory() as tmp:
        run, outside = lab(template, Path(tmp))
        before = snapshot(outside)
        apply(run, outside)
        with watching(outside) as touches:
            code, out, err = redq(*command(run))
        context = (
            f"{description} then {' '.join(map(str, command(run)))}: exit {code}\n{out}\n{err}"
        )
        assert not touches, f"{context}\nreached outside the run: {touches}"
        if command(run)[0] == "ls":  # a command over many runs: exit 1 exactly when one is damaged
            damaged = [row["path"] for row in json.loads(out) if row["status"] == "damaged"]
            assert code == (1 if damaged else 0), context
            assert all(f"damaged run {path}" in err for path in damaged), context
        else:
            assert code in (0, 2), context
        assert "Traceback" not in out + err, context
        if code in (1, 2):
            errors = [line for line in err.splitlines() if line.startswith("error:")]
            assert len(errors) == 1, context
        assert snapshot(outside) == before, context


@tiers(150)
def test_reading_a_damaged_run_exits_as_documented_and_never_touches_outside(small_run, examples):
    @fast(examples)
    @given(mutation=damage(), command=st.sampled_from(sorted(COMMANDS)))
    def reading(mutation, command):
        attack(small_run, mutation, COMMANDS[command])

    reading()


@tiers(30)
def test_resuming_a_damaged_run_exits_0_or_2_and_never_touches_outside(small_run, examples):
    @fast(examples)
    @given(
        mutation=damage(
            kinds=("meta key", "meta file", "pointer", "pointer link", "segments", "segments")
        )
    )
    def resuming(mutation):
        attack(small_run, mutation, lambda run: ["resume", run, "--quiet"])

    resuming()


FLAG_VALUES = {
    "--seed": st.integers(-5, 2**40).map(str) | st.text(max_size=4),
    "--lr": st.sampled_from(["inf", "-inf", "nan", "0", "-1", "1e-3", "1e308", "x"]),
    "--gamma": st.sampled_from(["0", "1", "1.5", "nan", "0.9"]),
    "--steps": st.integers(-3, 40).map(str),
    "--batch-size": st.integers(-1, 40).map(str),
    "--start-steps": st.integers(-1, 40).map(str),
    "--buffer-size": st.sampled_from(["0", "10", "100", str(10**13), "-4"]),
    "--hidden": st.sampled_from(["8", "8,8", "0", "-1,3", "a", "8x8", ""]),
    "--name": PATHS,
    "--env-kwarg": st.sampled_from(["g=bogus", "g=5", "nope=1", "=", "g"]),
    "--keep": st.integers(-1, 3).map(str),
    "--threads": st.integers(-1, 2).map(str),
}


@tiers(40)
def test_generated_train_command_lines_exit_0_or_2_and_stay_in_runs_dir(examples):
    @fast(examples)
    @given(
        flags=st.dictionaries(
            st.sampled_from(sorted(FLAG_VALUES)), st.none(), min_size=1, max_size=4
        ).flatmap(lambda keys: st.fixed_dictionaries({k: FLAG_VALUES[k] for k in keys}))
    )
    def train_command_line(flags):
        check_train_command_line(flags)

    train_command_line()


def check_train_command_line(flags: dict) -> None:
    """One command line: exit 0 or 2 without a traceback, nothing outside its runs folder
    touched."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "outside").mkdir()
        (tmp / "outside" / "notes.txt").write_text("mine")
        outside_before = snapshot(tmp / "outside")
        args = [
            "train",
            "Pendulum-v1",
            "--hidden",
            "8",
            "--batch-size",
            "8",
            "--start-steps",
            "20",
            "--steps",
            "30",
            "--eval-every",
            "0",
            "--quiet",
            "--runs-dir",
            tmp / "runs",
        ]
        for flag, value in flags.items():
            args += [flag, value.replace("OUTSIDE", str(tmp / "outside"))]
        code, out, err = redq(*args)
        context = f"{args}: exit {code}\n{out}\n{err}"
        assert code in (0, 2) and "Traceback" not in out + err, context
        assert snapshot(tmp / "outside") == outside_before, (
            context
        )  # notes.txt alone, its bytes unchanged
        assert sorted(p.name for p in tmp.iterdir()) in (["outside"], ["outside", "runs"]), context
        if code == 2:
            assert not (tmp / "runs").exists() or not any((tmp / "runs").iterdir()), context


@pytest.mark.parametrize("mutation", ["rewrite", "add"])
def test_the_command_line_check_fails_when_the_outside_folder_changes(monkeypatch, mutation):
    """The check above means something only if a command that changes `outside/` fails it."""

    def tampering_redq(*args):
        outside = Path(str(args[args.index("--runs-dir") + 1])).parent / "outside"
        if mutation == "rewrite":
            (outside / "notes.txt").write_text("changed")
        else:
            (outside / "extra.txt").write_text("new")
        return 0, "", ""

    monkeypatch.setattr(sys.modules[__name__], "redq", tampering_redq)
    with pytest.raises(AssertionError):
        check_train_command_line({})


# ---------------------------------------------------------------------------- the Python API

API_FIELDS = st.sampled_from(
    ["steps", "seed", "n_critics", "utd", "lr", "gamma", "batch_size", "threads", "hidden"]
)


@tiers(many=60, few=6)
def test_the_api_answers_any_argument_with_a_config_or_a_config_error(examples):
    """Generated values (any JSON-like type, bools, huge integers, NaN, text) for train_config's
    options and load_curves' arguments: a valid RunConfig whose fields have their declared types, or
    ConfigError / RunError; never another exception."""
    import dataclasses
    import typing

    from redq_cli import api
    from redq_cli.algo.config import RunConfig
    from redq_cli.checks import conforms

    hints = typing.get_type_hints(RunConfig)

    @fast(examples)
    @given(
        field=API_FIELDS,
        value=JSON,
        metric=SCALARS | st.sampled_from(["train", "eval"]),
        smooth=SCALARS,
    )
    def prop(field, value, metric, smooth):
        try:
            cfg = api.train_config("Pendulum-v1", "sac", **{field: value})
        except (api.ConfigError, api.RunError):
            pass
        else:
            for f in dataclasses.fields(cfg):
                assert (
                    conforms(getattr(cfg, f.name), hints[f.name])
                    or typing.get_origin(hints[f.name]) is tuple
                )
        try:
            api.load_curves([], metric=metric, smooth=smooth)
        except (api.ConfigError, api.RunError):
            pass

    prop()
