"""Adding an option is one field: a real RunConfig field and its `:param:` line, added to a copy of
the package, reach `redq train --help`, `--config`, `redq sweep` (passed through to each run) and
`api.train` with nothing else edited.

The steps this test follows are those of docs/training.md's "Adding an option". The copy runs in a
child process (PYTHONPATH at the copy), so this process's modules and registries are never patched.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest
from conftest import ROOT

ANCHOR = "    start_steps: int = 5000\n"
DECLARATION = "    knob_for_test: float = 0.5\n"
DOC_ANCHOR = "    :param start_steps:"
DOC = "    :param knob_for_test: A setting added by tests/test_adding_an_option.py.\n"
TINY_RUN = [
    "--steps",
    "30",
    "--start-steps",
    "20",
    "--batch-size",
    "8",
    "--hidden",
    "8",
    "--eval-every",
    "0",
    "--save-every",
    "0",
    "--threads",
    "1",
]

CHILD = textwrap.dedent("""
    import contextlib, io, json, sys
    from pathlib import Path
    import redq_cli
    # the copy, not this checkout
    assert redq_cli.__file__.startswith(sys.argv[1]), redq_cli.__file__
    from redq_cli import api
    from redq_cli.cli import main
    work, tiny = Path(sys.argv[2]), json.loads(sys.argv[3])

    def redq(*args):
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:
                code = exc.code
        return code, out.getvalue()

    def knob(run_dir):
        return json.loads((run_dir / "config.json").read_text())["knob_for_test"]

    report = {}
    code, out = redq("train", "--help")
    report["help"] = code == 0 and "--knob-for-test" in out and "[default: 0.5]" in out
    report["help"] = report["help"] and "added by tests/test_adding_an_option.py" in out
    (work / "options.toml").write_text("knob-for-test = 0.25\\n")
    code, out = redq("train", "Pendulum-v1", "--config", work / "options.toml", "--print-config")
    report["config"] = code == 0 and "knob-for-test = 0.25" in out
    code, out = redq("sweep", "--algo", "sac", "--env", "Pendulum-v1", "--knob-for-test", "0.75",
                     *tiny, "--workers", "1", "--runs-dir", work / "sweeps", "--name", "s")
    runs = [p for p in (work / "sweeps" / "s").iterdir() if (p / "config.json").is_file()]
    report["sweep"] = (code, [knob(p) for p in runs])
    trained = api.train("Pendulum-v1", "sac", runs_dir=work / "api", name="run",
                        knob_for_test=0.125,
                        **{k.lstrip("-").replace("-", "_"): (int(v) if v.isdigit() else v)
                           for k, v in zip(tiny[::2], tiny[1::2])})
    report["api"] = [trained.config.knob_for_test, knob(trained.run_dir)]
    print(json.dumps(report))
""")


@pytest.mark.slow  # copies the package and trains three tiny runs in a child process
def test_one_field_gives_the_flag_the_config_file_key_the_sweep_option_and_the_api_keyword(
    tmp_path,
):
    copy = tmp_path / "tree"
    shutil.copytree(
        ROOT / "redq_cli", copy / "redq_cli", ignore=shutil.ignore_patterns("__pycache__")
    )
    config_py = copy / "redq_cli" / "algo" / "config.py"
    source = config_py.read_text()
    assert source.count(ANCHOR) == 1 and source.count(DOC_ANCHOR) == 1
    source = source.replace(ANCHOR, DECLARATION + ANCHOR).replace(DOC_ANCHOR, DOC + DOC_ANCHOR)
    config_py.write_text(source)
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(copy), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(copy), str(work), json.dumps(TINY_RUN)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["help"] and report["config"], report
    assert report["sweep"] == [0, [0.75]], report
    assert report["api"] == [0.125, 0.125], report
