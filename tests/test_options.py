"""One definition per option: every RunConfig field is documented and has its flag (or is listed as
having none), every command option shows help and a default, the generated option lists match the
roles, and the command line starts without importing torch."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys

import pytest
from conftest import ROOT, redq

from redq_cli.algo.config import ConfigError, RunConfig, field_default, resolve_config
from redq_cli.algo.field_roles import ALGORITHM_FIELDS, RESUME_SAFE_FIELDS, resume_config
from redq_cli.algo.options_to_config import BENCH_SETTINGS, OPTION_NAMES, config_from_options
from redq_cli.cli.app import build_command
from redq_cli.cli.flags import NO_FLAG, OPTIONS, SWEEP_OWN, param_docs, passthrough_names, shown
from redq_cli.sweep.axes import AXES, AXIS_SPECS

DECLARED_FIELDS = dataclasses.fields(RunConfig)


def click_params(command_name: str) -> dict[str, object]:
    command = build_command().commands[command_name]
    return {param.name: param for param in command.params}


def test_every_field_is_documented_and_has_a_flag_or_is_listed_without_one():
    docs = param_docs()
    assert set(docs) == {f.name for f in DECLARED_FIELDS}, "each field needs its :param: line"
    for f in DECLARED_FIELDS:
        spec = OPTIONS[f.name]
        if f.name in NO_FLAG:
            assert not spec.flags and f.name not in passthrough_names()
            assert f.name not in RESUME_SAFE_FIELDS or f.name == "log_every", (
                f"{f.name}: nothing could override it"
            )
        else:
            assert spec.help == docs[f.name] and spec.panel, f.name
    for name in AXES:
        assert AXIS_SPECS[name][0].help, f"{name}: a sweep axis needs its comma-list option's help"
    assert set(SWEEP_OWN) <= set(OPTIONS) and set(AXES) <= set(OPTIONS)


def test_a_new_field_gets_its_flag_from_its_name_type_and_docs():
    @dataclasses.dataclass
    class WithANewField(RunConfig):
        """:param knob_value: A knob.
            on two lines.
        :param fast: A switch.
        """

        knob_value: int = 3
        fast: bool = False

    assert param_docs(WithANewField) == {"knob_value": "A knob. on two lines.", "fast": "A switch."}
    assert OPTIONS["buffer_size"].flags == ("--buffer-size",)
    assert OPTIONS["compile"].flags == ("--compile/--no-compile",)
    assert OPTIONS["buffer_size"].panel == "Training" and OPTIONS["gamma"].panel == "Algorithm"


@pytest.mark.parametrize(
    "name", ["train", "resume", "eval", "render", "watch", "sweep", "plot", "ls", "bench"]
)
def test_every_option_has_help_and_shows_its_default(name):
    for param in build_command().commands[name].params:
        if param.param_type_name != "option" or param.name == "help":
            continue
        assert param.help, f"redq {name} {param.opts}: no help"
        assert "[default:" in param.help, f"redq {name} {param.opts}: no [default: ...] in its help"


def test_train_has_a_flag_for_every_field_that_declares_one_and_keeps_the_flag_names():
    params = click_params("train")
    for f in DECLARED_FIELDS:
        spec = OPTIONS[f.name]
        if spec.flags:
            assert f.name in params and set(params[f.name].opts) >= {
                s for flag in spec.flags for s in flag.split("/") if not s.startswith("--no-")
            }
    assert params["n_critics"].opts == ["-N", "--n-critics"] and params["env_kwargs"].opts == [
        "--env-kwarg"
    ]
    assert params["hidden"].opts == ["--hidden"] and params["env"].param_type_name == "argument"


def test_resume_offers_exactly_the_safe_fields_and_refuses_every_fixed_one():
    params = click_params("resume")
    safe_with_flags = {name for name in RESUME_SAFE_FIELDS if OPTIONS[name].flags}
    assert set(params) - {"run", "quiet", "track", "help"} == safe_with_flags  # the session's own
    assert {"steps", "keep", "device", "compile"} <= safe_with_flags and "lr" not in params
    saved = resolve_config("sac", steps=1000, start_steps=256, batch_size=64)
    assert resume_config(saved, {"keep": 7, "compile": True}).keep == 7
    for name in ALGORITHM_FIELDS:
        with pytest.raises(ConfigError, match=f"cannot change {name}"):
            resume_config(
                saved, {name: "changed"}
            )  # refused by name, before any value is looked at
    assert not set(ALGORITHM_FIELDS) & set(RESUME_SAFE_FIELDS) and "env" not in ALGORITHM_FIELDS


@pytest.mark.slow  # its first --dry-run times the configuration (--no-estimate would not)
def test_sweep_axes_and_pass_through_follow_the_roles(tmp_path):
    params = click_params("sweep")
    assert {"seeds" if a == "seed" else a for a in AXES} <= set(params)
    # a pass-through option reaches every run; an axis given as a train option is refused with the
    # sweep's flag
    code, out, err = redq(
        "sweep",
        "--env",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--lr",
        "0.002",
        "--hidden",
        "8,8",
        "--runs-dir",
        tmp_path,
        "--dry-run",
        "--steps",
        "1000",
        "--start-steps",
        "256",
    )
    assert code == 0, err
    code, _, err = redq(
        "sweep", "--env", "Pendulum-v1", "--seed", "3", "--runs-dir", tmp_path, "--dry-run"
    )
    assert code == 2 and "--seed (use --seeds)" in err


def test_bench_takes_the_settings_marked_for_it():
    params = click_params("bench")
    assert set(BENCH_SETTINGS) <= set(params)
    assert (
        params["device"].default == "cpu" and params["steps"].default == 20
    )  # bench's own --steps
    assert {"lr", "seed", "eval_every"}.isdisjoint(params)


def test_config_from_options_takes_flag_text_or_values_alike():
    from_text = config_from_options(
        "Pendulum-v1",
        "sac",
        hidden="32x32",
        alpha="0.2",
        env_kwargs=["g=9.5"],
        start_steps=256,
        batch_size=64,
    )
    from_values = config_from_options(
        "Pendulum-v1",
        "sac",
        hidden=(32, 32),
        alpha=0.2,
        env_kwargs={"g": 9.5},
        start_steps=256,
        batch_size=64,
    )
    assert from_text.to_json() == from_values.to_json()
    assert (from_text.policy_hidden, from_text.critic_hidden, from_text.alpha) == (
        (32, 32),
        (32, 32),
        0.2,
    )
    assert from_text.steps == 100_000 and from_text.env_kwargs == {
        "g": 9.5
    }  # the env's default length
    assert config_from_options("lunar", "crossq").critic_hidden == (
        1024,
        1024,
    )  # the preset's, not the field's
    with pytest.raises(ConfigError, match="--hidden expects comma-separated widths"):
        config_from_options("Pendulum-v1", hidden="wide")
    assert set(OPTION_NAMES) == set(OPTIONS) == {f.name for f in DECLARED_FIELDS} | {"hidden"}


# ---------------------------------------------------------------------------- a torch-free start

# Runs each command line through main() in one fresh interpreter; after each, says whether torch was
# imported.
_CHILD = """
import contextlib, io, json, sys
from redq_cli.cli import main
report = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    report.append({"argv": argv, "code": code, "torch": "torch" in sys.modules,
                   "out": out.getvalue(), "err": err.getvalue()})
    if "torch" in sys.modules:
        break
print(json.dumps(report))
"""
COMMANDS = ["train", "resume", "eval", "render", "watch", "sweep", "plot", "ls", "bench"]


def run_fresh(argvs: list[list[str]]) -> list[dict]:
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, json.dumps(argvs)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def assert_torch_free(report: list[dict], argvs: list[list[str]]) -> None:
    imported = [r["argv"] for r in report if r["torch"]]
    assert not imported, f"imported torch: redq {' '.join(imported[0])}"
    assert len(report) == len(argvs)


def test_help_version_ls_and_option_errors_import_no_torch(tmp_path):
    argvs = [
        ["--help"],
        ["--version"],
        *[[name, "--help"] for name in COMMANDS],
        ["ls", str(tmp_path)],
        ["ls", str(tmp_path), "--json"],
        ["train", "--algo", "nope"],
        ["train", "--hidden", "wide"],
        ["train", "--seed", "-1"],
        ["train", "-N", "2", "-M", "3"],
        ["train", "--steps", "x"],
        ["train", "--alpha", "-1"],
        ["resume", str(tmp_path / "missing")],
        ["resume", str(tmp_path), "--keep", "x"],
        ["sweep", "--seeds", "3-1"],
        ["sweep", "--algo", "nope"],
        ["bench", "--steps", "0"],
        ["bench", "--precision", "fp8"],
        ["bench", "-N", "2", "-M", "5"],
    ]
    report = run_fresh(argvs)
    assert_torch_free(report, argvs)
    codes = {" ".join(r["argv"][:3]): r["code"] for r in report}
    assert all(r["code"] == 0 for r in report[: len(COMMANDS) + 4]), report[: len(COMMANDS) + 4]
    assert all(
        r["code"] == 2 and r["err"].startswith("error:") for r in report[len(COMMANDS) + 4 :]
    ), codes
    assert json.loads(report[len(COMMANDS) + 3]["out"]) == []


@pytest.mark.slow
def test_ls_and_resume_option_errors_on_a_real_run_import_no_torch(small_run):
    argvs = [
        ["ls", str(small_run.parent)],
        ["ls", str(small_run), "--json"],
        ["resume", str(small_run), "--keep", "0"],
        ["resume", str(small_run), "--device", "tpu"],
    ]
    report = run_fresh(argvs)
    assert_torch_free(report, argvs)
    assert report[0]["code"] == 0 and small_run.name in report[0]["out"]
    assert [row["name"] for row in json.loads(report[1]["out"])] == [small_run.name]
    assert [r["code"] for r in report[2:]] == [2, 2] and "--keep must be at least 1" in report[2][
        "err"
    ]


# ------------------------------------------------------------------------- docs/training.md's table


def documented_defaults() -> dict[str, str]:
    """flag -> the default cell of docs/training.md's options table ('a / b' cells split between 'x
    / y' flags)."""
    rows = {}
    for line in (ROOT / "docs" / "training.md").read_text().splitlines():
        if line.startswith("| `-"):
            flags_cell, default_cell = [cell.strip() for cell in line.strip("|").split(" | ")][:2]
            flags = re.findall(r"`(-[-\w]+)", flags_cell)
            defaults = (
                default_cell.split(" / ") if " / " in flags_cell else [default_cell] * len(flags)
            )
            rows.update(zip(flags, defaults))
    return rows


def leading_value(text: str) -> str:
    """'`256,256` (crossq: ...)' -> '256,256'; '3e-4; crossq 1e-3' -> '3e-4': the default before any
    note."""
    return re.split(r" \(|;", text.replace("`", ""), maxsplit=1)[0].strip()


def test_the_training_docs_table_lists_every_option_with_its_declared_default():
    documented = documented_defaults()
    fields = {f.name for f in dataclasses.fields(RunConfig)}
    for name, spec in OPTIONS.items():
        if not spec.flags or spec.positional:
            continue  # config.json only, or the ENV argument
        short = [flag for flag in spec.flags if len(flag) == 2]
        cell = documented.get(spec.long_flag) or (documented.get(short[0]) if short else None)
        assert cell is not None, (
            f"{spec.long_flag} is missing from docs/training.md's options table"
        )
        declared = (
            spec.default_text
            if spec.default_text is not None or name not in fields
            else shown(field_default(name))
        )
        assert leading_value(cell) == leading_value(declared), (spec.long_flag, cell, declared)


def test_the_table_check_reads_a_cell_as_the_docs_write_it():
    assert leading_value("`256,256` (crossq: critics `1024,1024`)") == "256,256"
    assert leading_value("256,256; crossq 1024,1024 (the paper: 2048,2048)") == "256,256"
    assert leading_value("0 (torch's default)") == leading_value("0") != leading_value("1")
