"""`--threads 0` (train/thread_governor.py): the governor keeps the faster thread count on a
simulated quiet machine and on a busy one, follows a change of load, and never changes what a run
learns."""

from __future__ import annotations

import json

import pytest
from conftest import TINY, assert_same_weights, final_tensors, only_run, read_rows, redq

from redq_cli.train import thread_governor
from redq_cli.train.thread_governor import ThreadGovernor, faster_thread_count


class Machine:
    """A simulated CPU: seconds per training step as a function of the thread count and the time."""

    def __init__(self, step_s):
        self.step_s, self.now, self.threads, self.calls = step_s, 0.0, None, []

    def set_threads(self, count):
        self.threads = count
        self.calls.append(count)

    def clock(self):
        return self.now

    def train(self, governor, steps, start=0):
        for step in range(start + 1, start + steps + 1):
            self.now += self.step_s(self.threads, self.now)
            governor.progress(step)


def test_a_busy_machine_trains_on_one_thread_and_checks_ever_less_often():
    # two threads wait on each other while other work holds the cores: 10x slower
    # (measured: 0.9 vs 10.6)
    machine = Machine(lambda threads, now: 1.0 if threads == 2 else 0.1)
    governor = ThreadGovernor(2, 0, machine.set_threads, machine.clock)
    machine.train(governor, 40_000)  # 4,000 s at one thread
    assert governor.threads == 1 and governor.switches == 0
    assert governor.seconds_at[2] / (governor.seconds_at[1] + governor.seconds_at[2]) < 0.03
    assert 4 <= governor.checks <= 15  # 30 s, 60 s, ... up to every 480 s


def test_a_quiet_machine_takes_all_cores_when_they_are_faster():
    machine = Machine(lambda threads, now: 0.10 if threads == 2 else 0.14)
    governor = ThreadGovernor(2, 0, machine.set_threads, machine.clock)
    machine.train(governor, 20_000)
    assert governor.threads == 2 and governor.switches == 1
    assert governor.seconds_at[1] / (governor.seconds_at[1] + governor.seconds_at[2]) < 0.05


def test_equal_counts_keep_one_thread():
    # within the switching margin: the count that leaves a core to others stays
    machine = Machine(lambda threads, now: 0.0100 if threads == 2 else 0.0102)
    governor = ThreadGovernor(2, 0, machine.set_threads, machine.clock)
    machine.train(governor, 50_000)
    assert governor.threads == 1 and governor.switches == 0


def test_load_that_comes_later_sends_the_run_back_to_one_thread_within_the_longest_interval():
    busy_from = 2000.0
    machine = Machine(
        lambda threads, now: (
            (0.010 if threads == 2 else 0.014)
            if now < busy_from
            else (0.1 if threads == 2 else 0.02)
        )
    )
    governor = ThreadGovernor(2, 0, machine.set_threads, machine.clock)
    while machine.now < busy_from:
        machine.train(governor, 1000, start=int(machine.now * 1000))
    assert governor.threads == 2
    step = 10**7
    while machine.now < busy_from + thread_governor.LAST_CHECK_S + 30:
        machine.train(governor, 100, start=step)
        step += 100
    assert governor.threads == 1 and governor.switches == 2


def test_the_warm_up_is_not_timed_and_one_thread_is_where_it_starts():
    machine = Machine(lambda threads, now: 0.01)
    governor = ThreadGovernor(2, 5000, machine.set_threads, machine.clock)
    assert machine.calls == [1]
    machine.train(governor, 5000)
    assert machine.calls == [1] and governor.checks == 0 and sum(governor.seconds_at.values()) == 0


def test_an_evaluation_inside_a_window_does_not_decide():
    # every 50th step of the one-thread window takes a second (an evaluation); the median step
    # decides
    def step_s(threads, now):
        step_s.n += 1
        return 1.0 if threads == 1 and step_s.n % 50 == 0 else (0.010 if threads == 1 else 0.014)

    step_s.n = 0
    machine = Machine(step_s)
    governor = ThreadGovernor(2, 0, machine.set_threads, machine.clock)
    machine.train(governor, 20_000)
    assert governor.threads == 1 and governor.switches == 0


def test_faster_thread_count_for_timing_loops():
    calls = []
    assert faster_thread_count(lambda n: 0.01 if n == 2 else 0.02, calls.append, cores=2) == 2
    assert calls[-1] == 2
    assert faster_thread_count(lambda n: 0.05 if n == 2 else 0.02, calls.append, cores=2) == 1
    assert calls[-1] == 1
    assert (
        faster_thread_count(
            lambda n: pytest.fail("a single core is not timed"), calls.append, cores=1
        )
        == 1
    )


@pytest.mark.slow  # two runs of 500 steps
def test_a_governed_run_learns_exactly_what_a_one_thread_run_learns(tmp_path, monkeypatch):
    """Checks every few steps, so the run switches counts many times; the numbers are those of one
    thread."""
    monkeypatch.setattr(thread_governor, "WINDOW_S", 0.0)
    monkeypatch.setattr(thread_governor, "MIN_STEPS", 3)
    monkeypatch.setattr(thread_governor, "FIRST_CHECK_S", 0.0)
    monkeypatch.setattr(thread_governor, "LAST_CHECK_S", 0.0)
    monkeypatch.setattr(thread_governor, "usable_cores", lambda: 2)
    monkeypatch.setattr(
        thread_governor, "SWITCH_MARGIN", 0.0
    )  # always take the other count: many switches
    args = (
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "500",
        "--eval-every",
        "250",
        "--eval-episodes",
        "1",
        "--seed",
        "4",
        "--runs-dir",
    )
    tiny_auto = [a if a != "1" or TINY[i - 1] != "--threads" else "0" for i, a in enumerate(TINY)]
    redq(*args, tmp_path / "one", *TINY, check=True)
    redq(*args, tmp_path / "auto", *tiny_auto, check=True)
    one, auto = only_run(tmp_path / "one"), only_run(tmp_path / "auto")
    assert read_rows(one / "episodes.csv") == read_rows(auto / "episodes.csv")
    assert read_rows(one / "evals.csv") == read_rows(auto / "evals.csv")
    assert_same_weights(final_tensors(one), final_tensors(auto))
    session = json.loads((auto / "status.json").read_text())["sessions"][-1]
    assert session["threads_auto"]["switches"] >= 10
    assert set(session["threads_auto"]["seconds_at"]) == {"1", "2"}
    assert "threads_auto" not in json.loads((one / "status.json").read_text())["sessions"][-1]
