"""bench/attacks.py's machinery: the forked runner (bench/forked.py) and the before/after record
(bench/attack_results.py).

The attack counts in bench/results/attacks.json are only as good as the runner: a child's exit code
and output must come back as a fresh interpreter's would, a hang must be ended with everything it
started (a sweep's workers hold the output pipe too), and the side-by-side counts must add up.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "bench"))
from attack_results import markdown_table, side_by_side  # noqa: E402
from forked import Forked  # noqa: E402


def test_a_forked_command_returns_its_exit_code_and_output_and_runs_no_atexit_of_the_runner(
    tmp_path,
):
    code = "import sys; print('hi'); print('err', file=sys.stderr); sys.exit(int(sys.argv[1]))"
    proc = Forked(["python", code, "3"], str(tmp_path), dict(os.environ), None)
    text, _ = proc.communicate(timeout=60)
    assert proc.returncode == 3 and sorted(text.splitlines()) == [
        "err",
        "hi",
    ]  # stdout is block-buffered on a pipe
    crash = Forked(["python", "raise ValueError('boom')"], str(tmp_path), dict(os.environ), None)
    text, _ = crash.communicate(timeout=60)
    assert crash.returncode == 1 and "Traceback" in text and "ValueError: boom" in text


def test_a_hang_is_ended_with_what_it_started(tmp_path):
    code = (
        "import subprocess, time; subprocess.Popen(['sleep', '300']); "
        "print('started', flush=True); "
        "time.sleep(300)"
    )
    proc = Forked(["python", code], str(tmp_path), dict(os.environ), None)
    with pytest.raises(subprocess.TimeoutExpired):
        proc.communicate(timeout=10)
    proc.kill()
    start = time.monotonic()
    text, _ = proc.communicate(timeout=30)  # EOF: the grandchild holding the pipe is gone too
    assert time.monotonic() - start < 30 and "started" in text and proc.returncode == -9


def test_before_and_after_are_counted_per_class_side_by_side():
    def result(name, klass, held):
        return {
            "attack": name,
            "class": klass,
            "held": held,
            "exit": 0 if held else None,
            "problems": [] if held else ["hang"],
            "last_line": "x",
            "does": "redq eval",
        }

    passes = {
        "before": {
            "results": [result("a", "c1", False), result("b", "c1", True), result("c", "c2", False)]
        },
        "after": {
            "results": [result("a", "c1", True), result("b", "c1", True), result("c", "c2", True)]
        },
    }
    doc = side_by_side(passes)
    assert doc["by_class"] == {
        "c1": {"before": {"held": 1, "broke": 1}, "after": {"held": 2, "broke": 0}},
        "c2": {"before": {"held": 0, "broke": 1}, "after": {"held": 1, "broke": 0}},
    }
    assert [row["before"]["held"] for row in doc["attacks"]] == [False, True, False]
    assert "| c1 | 1 / 1 | 2 / 0 |" in markdown_table(doc)
