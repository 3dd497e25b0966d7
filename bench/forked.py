"""Commands for bench/attacks.py run in a child forked from this already-warmed interpreter.

A fresh `python -m redq_cli` pays the interpreter's, torch's and the CLI's imports on every
attack (about 2 s on an idle machine, 30-40 s on a loaded one). Here the imports happen once, in
the attack runner; each command then runs in its own forked process, so that a hang can still be
killed, resource limits and signals still apply to that command alone, and nothing it does (an
exit, a signal handler it installs, a module-level cache it fills) reaches the runner or the next
attack. The child runs `redq_cli`'s `__main__` module exactly as `python -m redq_cli` would, or
the API code exactly as `python -c CODE RUN` would.

What this cannot imitate is an interruption *during* those imports, so the runner starts a fresh
interpreter for attacks that signal at start-up, and for sweeps, whose workers are separate
interpreters anyway.
"""

from __future__ import annotations

import os
import runpy
import sys
import traceback
from typing import Callable, Optional


def warm() -> None:
    """Import what every command imports, so that forked children start with it loaded."""
    import redq_cli.cli  # noqa: F401 - the CLI, its commands and torch


class Forked:
    """A forked child with the interface bench/attacks.py uses of subprocess.Popen (poll,
    send_signal, communicate with a timeout, kill, returncode); stdout and stderr together, as
    text."""

    def __init__(self, argv: list[str], cwd: str, env: dict, preexec: Optional[Callable[[], None]]):
        sys.stdout.flush()
        sys.stderr.flush()
        read, write = os.pipe()
        self.pid = os.fork()
        if self.pid == 0:  # the child: never returns
            os.close(read)
            _child(argv, cwd, env, preexec, write)
        os.close(write)
        self._pipe = os.fdopen(read, "r", errors="replace")
        self.returncode: Optional[int] = None
        self._chunks: list[bytes] = []

    def poll(self) -> Optional[int]:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, signum)

    def kill(self) -> None:
        import signal

        # the whole group, even when the child itself is gone: what it started may hold the pipe
        try:
            os.killpg(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def communicate(self, timeout: Optional[float] = None) -> tuple[str, None]:
        """Read everything the child prints, then wait for it; subprocess.TimeoutExpired past
        `timeout`."""
        import selectors
        import subprocess
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        chunks = self._chunks  # kept across a timeout, as subprocess's communicate keeps them
        with selectors.DefaultSelector() as sel:
            sel.register(self._pipe, selectors.EVENT_READ)
            while True:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise subprocess.TimeoutExpired("forked redq", timeout)
                if not sel.select(left):
                    continue
                data = os.read(self._pipe.fileno(), 65536)
                if not data:
                    break
                chunks.append(data)
        self._pipe.close()
        _, status = os.waitpid(self.pid, 0)
        self.returncode = os.waitstatus_to_exitcode(status)
        return b"".join(chunks).decode(errors="replace"), None


def _child(argv: list[str], cwd: str, env: dict, preexec, write: int) -> None:
    code = 1
    try:
        os.setsid()  # a session of its own: a hang is ended with whatever it started (Forked.kill)
        os.dup2(write, 1)
        os.dup2(write, 2)
        os.close(write)
        # Streams on the new descriptors, as a fresh interpreter's on a pipe (the runner's own may
        # be replaced, e.g. by pytest's capture, and would not reach the pipe).
        sys.stdout = open(1, "w", closefd=False)
        sys.stderr = open(2, "w", closefd=False, errors="backslashreplace", buffering=1)
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(env)
        if preexec is not None:
            preexec()
        if argv[0] == "python":  # python -c CODE ARGS...
            sys.argv = ["-c", *argv[2:]]
            exec(compile(argv[1], "<string>", "exec"), {"__name__": "__main__"})
        else:  # python -m redq_cli ARGS...
            sys.argv = [sys.executable, *argv]
            runpy.run_module("redq_cli", run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = _exit_code(exc.code)
    except BaseException:  # noqa: BLE001 - what the interpreter does with an uncaught exception
        traceback.print_exc()
        code = 1
    finally:
        try:
            for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
                try:
                    stream.flush()
                except (OSError, ValueError, AttributeError):
                    pass
        finally:
            os._exit(
                code
            )  # no atexit handlers: they are the runner's (its temporary folders among them)


def _exit_code(value) -> int:
    if value is None:
        return 0
    if isinstance(value, int):
        return value & 0xFF
    print(value, file=sys.stderr)
    return 1
