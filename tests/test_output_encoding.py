"""Output for any terminal (issue 41 item 8): on a stdout or stderr that is not Unicode the real
entry point writes ASCII ("±" as "+/-", "×" as "x"), never a UnicodeEncodeError and never UTF-8
bytes behind the stream's back. These tests start `python -m redq_cli`, because what they test is
the encoding a fresh process gets from its environment (cli/output_encoding.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import ROOT, copy_run

# Two ways a terminal is not UTF-8: Python told so, and the C locale with UTF-8 mode and locale
# coercion off (as on a system without a UTF-8 locale).
NOT_UNICODE = {
    "PYTHONIOENCODING=ascii": {"PYTHONIOENCODING": "ascii"},
    "LC_ALL=C": {"LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0", "PYTHONCOERCECLOCALE": "0"},
}
LOCALE_VARIABLES = (
    "PYTHONIOENCODING",
    "PYTHONUTF8",
    "PYTHONCOERCECLOCALE",
    "LC_ALL",
    "LC_CTYPE",
    "LANG",
)


def redq_process(*args, terminal: dict, cwd) -> subprocess.CompletedProcess:
    """`python -m redq_cli ARGS` with the terminal's locale settings; output kept as bytes."""
    env = {k: v for k, v in os.environ.items() if k not in LOCALE_VARIABLES}
    env.update(
        terminal, PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]), COLUMNS="100"
    )
    return subprocess.run(
        [sys.executable, "-m", "redq_cli", *map(str, args)],
        env=env,
        cwd=cwd,
        capture_output=True,
        timeout=300,
    )


def as_ascii(data: bytes, what: str) -> str:
    try:
        return data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise AssertionError(
            f"{what} is not ASCII: {data[max(0, exc.start - 40) : exc.end + 20]!r}"
        )


@pytest.mark.parametrize("terminal", NOT_UNICODE.values(), ids=NOT_UNICODE.keys())
def test_help_on_a_terminal_that_is_not_unicode_is_ascii(terminal, tmp_path):
    ran = redq_process("plot", "--help", terminal=terminal, cwd=tmp_path)
    assert ran.returncode == 0, ran.stderr
    assert "(+/-1 std)" in as_ascii(ran.stdout, "`redq plot --help`")  # --band's "±1 std"


# How the folder name runs×2 reads back: under PYTHONIOENCODING=ascii the argument is text and "×"
# is spelled "x"; in the C locale its two UTF-8 bytes are not text (Python keeps them as escapes).
SPELLED_NAME = {"PYTHONIOENCODING=ascii": "runsx2", "LC_ALL=C": "runs??2"}


@pytest.mark.parametrize("terminal", NOT_UNICODE.keys())
def test_an_error_naming_a_path_that_is_not_ascii_is_one_ascii_line(terminal, tmp_path):
    ran = redq_process("ls", tmp_path / "runs×2", terminal=NOT_UNICODE[terminal], cwd=tmp_path)
    err = as_ascii(ran.stderr, "the error line")
    assert ran.returncode == 2 and err.startswith("error: ") and len(err.splitlines()) == 1, err
    assert SPELLED_NAME[terminal] in err, err


@pytest.mark.slow  # starts torch in a fresh process and plays an episode
def test_eval_on_an_ascii_terminal_prints_its_table_in_ascii(small_run, tmp_path):
    run = copy_run(small_run, tmp_path)
    ascii_terminal = NOT_UNICODE["PYTHONIOENCODING=ascii"]
    ran = redq_process("eval", run, "--episodes", "1", terminal=ascii_terminal, cwd=tmp_path)
    out, err = as_ascii(ran.stdout, "eval's table"), as_ascii(ran.stderr, "eval's stderr")
    assert ran.returncode == 0 and "Traceback" not in err and "UnicodeEncodeError" not in err, err
    assert "return mean +/- std" in out, out  # the table's "return mean ± std" row
