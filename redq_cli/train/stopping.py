"""Stopping a training session cleanly: the flag the loop polls, and the signals that set it.

Ctrl-C, SIGTERM and SIGHUP ask the loop to stop after the current step and save a checkpoint; the
same command then resumes the run. The trainer reads the flag; run_session installs the handlers.
"""

from __future__ import annotations

import signal
import sys
from contextlib import contextmanager


class StopFlag:
    """Set by a signal handler; the loop finishes the current step, saves and returns."""

    def __init__(self) -> None:
        self.requested = False
        self.reason = ""
        self.in_save = False  # a checkpoint is being written: a second signal lets it finish

    def request(self, reason: str = "interrupted") -> None:
        self.requested, self.reason = True, reason

    @contextmanager
    def saving(self):
        self.in_save = True
        try:
            yield
        finally:
            self.in_save = False


def signal_handler(stop: StopFlag):
    """The handler of Ctrl-C, SIGTERM and SIGHUP: the first asks the loop to stop after the current
    step and save; another one gives up at once, except while a checkpoint is being written, which
    it lets finish (the loop then stops, exit 130 with the checkpoint saved)."""

    def handler(signum, _frame):
        if stop.in_save:
            print(
                "saving the checkpoint; training stops once it is written",
                file=sys.stderr,
                flush=True,
            )
            stop.request(signal.Signals(signum).name)
            return
        if stop.requested:  # second Ctrl-C outside a save: give up immediately
            raise KeyboardInterrupt
        stop.request(signal.Signals(signum).name)

    return handler


@contextmanager
def stop_on_signals(stop: StopFlag):
    """Ctrl-C, SIGTERM and SIGHUP (terminal closed) ask the loop to stop after the current step and
    save."""
    handler = signal_handler(stop)
    previous = {
        s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    }
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
