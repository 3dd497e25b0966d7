"""`--threads 0`: train on one thread or on all cores, whichever this machine gives more steps on
now.

torch's default of one thread per core is the fast choice on a quiet machine and the slow one on a
busy one: its threads wait for each other at every parallel product while other processes hold the
cores, and a second training run beside it made SAC 5 to 10 times slower than on one thread
(docs/performance.md). No fixed count is right in both cases, so the governor measures: after the
warm-up it times a short window on each candidate, keeps the faster, and checks again at growing
intervals (the load may come or go), always timing the pair back to back so a change of load between
them cannot decide. It is a listener of the trainer's events and never touches what is learned: the
products give the same bits on one thread as on two (tests/test_thread_governor.py checks it for the
run's updates).
"""

from __future__ import annotations

import os
import statistics
import time
from typing import Any, Callable, Optional

from redq_cli.train.events import TrainEvents

WINDOW_S = 2.0  # each candidate's timing window (and at least MIN_STEPS steps)
MIN_STEPS = 10
FIRST_CHECK_S = (
    30.0  # time on the chosen count before the next check; doubles while the choice holds
)
LAST_CHECK_S = 480.0
SWITCH_MARGIN = 1.05  # the other count must be this much faster to take over


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


class ThreadGovernor(TrainEvents):
    """Chooses between one thread and `cores` threads by timing both (module docstring)."""

    def __init__(
        self,
        cores: int,
        start_steps: int,
        set_threads: Callable[[int], None],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.candidates = (1, cores)
        self.start_steps = start_steps
        self.set_threads, self.clock = set_threads, clock
        self.window_s, self.first_check_s, self.last_check_s = WINDOW_S, FIRST_CHECK_S, LAST_CHECK_S
        self.threads = 1  # safe on a busy machine until measured
        self.set_threads(1)
        self.interval_s = self.first_check_s
        self.trial: list[int] = []  # the counts still to time in this check, in order
        self.timed: dict[int, float] = {}  # this check's median seconds per step, by thread count
        self.window: list[float] = []
        self.window_start: Optional[float] = None
        self.last_tick: Optional[float] = None
        self.next_check: Optional[float] = None  # None: check as soon as updates begin
        self.seconds_at = {count: 0.0 for count in self.candidates}
        self.checks = 0
        self.switches = 0

    def progress(self, step: int) -> None:
        now = self.clock()
        last, self.last_tick = self.last_tick, now
        if (
            last is None or step <= self.start_steps
        ):  # the warm-up has no updates: threads do not matter
            return
        self.seconds_at[self.threads] += now - last
        if self.trial:
            self._time_window(now, now - last)
        elif self.next_check is None or now >= self.next_check:
            self._begin_check(now)

    def _begin_check(self, now: float) -> None:
        other = self.candidates[1] if self.threads == self.candidates[0] else self.candidates[0]
        self.trial, self.timed = [self.threads, other], {}
        self._start_window(now)

    def _start_window(self, now: float) -> None:
        self._use(self.trial[0])
        self.window, self.window_start = [], now

    def _time_window(self, now: float, step_s: float) -> None:
        self.window.append(step_s)
        if len(self.window) < MIN_STEPS or now - self.window_start < self.window_s:
            return
        # The median step: an evaluation or a checkpoint inside the window does not decide.
        self.timed[self.trial.pop(0)] = statistics.median(self.window)
        if self.trial:
            self._start_window(now)
            return
        kept, other = list(self.timed)
        best = other if self.timed[kept] > self.timed[other] * SWITCH_MARGIN else kept
        self.checks += 1
        if best != kept:
            self.switches += 1
            self.interval_s = self.first_check_s
        else:
            self.interval_s = min(self.interval_s * 2, self.last_check_s)
        self._use(best)
        self.next_check = now + self.interval_s

    def _use(self, threads: int) -> None:
        if threads != self.threads:
            self.set_threads(threads)
            self.threads = threads

    def summary(self) -> dict[str, Any]:
        """What status.json records of the session: the seconds trained at each count, checks and
        switches."""
        return {
            "chosen_by": "measurement (--threads 0)",
            "now": self.threads,
            "checks": self.checks,
            "switches": self.switches,
            "seconds_at": {str(k): round(v, 1) for k, v in self.seconds_at.items()},
        }


def faster_thread_count(
    seconds_per_step_at: Callable[[int], float],
    set_threads: Callable[[int], None],
    cores: Optional[int] = None,
) -> int:
    """One check of the governor's, for a timing loop (`redq bench`, the estimate's probe) rather
    than a run: time one thread, then all cores, set and return the faster (one thread on a single
    core)."""
    cores = usable_cores() if cores is None else cores
    if cores < 2:
        set_threads(1)
        return 1
    timed = {}
    for count in (1, cores):
        set_threads(count)
        timed[count] = seconds_per_step_at(count)
    best = cores if timed[1] > timed[cores] * SWITCH_MARGIN else 1
    set_threads(best)
    return best
