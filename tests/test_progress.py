"""The live display: update-phase rate and ETA (fake clock), time-based scalars, numbers restored on
resume."""

from __future__ import annotations

import csv
import io
import json
import math
import re
from types import SimpleNamespace

import pytest

from redq_cli.algo.config import resolve_config
from redq_cli.runs.store import CheckpointStore
from redq_cli.train.events import TrainEvents
from redq_cli.train.progress import PlainProgress, RateMeter
from redq_cli.train.session import resume_run, start_run
from redq_cli.train.trainer import Trainer


class FakeClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


# ---------------------------------------------------------------------------- rate and ETA


def test_warm_up_steps_never_enter_the_rate():
    meter = RateMeter(start_step=1000, window_s=120, min_span_s=10)
    for t in range(0, 11):  # warm-up: 100 steps/s, step 1000 reached at t=10
        meter.add(float(t), 100 * t)
        assert meter.rate() is None and meter.rate_text(100 * t) == (
            "warm-up" if t < 10 else "measuring"
        )
    for t in range(11, 20):  # updates at 2 steps/s: still measuring (span < 10 s)
        meter.add(float(t), 1000 + 2 * (t - 10))
        assert meter.rate() is None and meter.eta(1000, 5000) is None
    meter.add(20.0, 1020)
    assert meter.rate() == pytest.approx(
        20 / 10
    )  # (1020 - 1000) / (20 - 10): no warm-up step in it
    assert meter.eta(1020, 5000) == pytest.approx((5000 - 1020) / 2.0)
    assert meter.rate_text(1020) == "2.0 steps/s"


def test_rate_is_over_the_last_window_and_follows_a_change_of_speed():
    def step_at(t: int) -> int:  # 10 steps/s for 200 s, then 30 steps/s
        return 10 * t if t <= 200 else 2000 + 30 * (t - 200)

    meter = RateMeter(start_step=0, window_s=120, min_span_s=10)
    for t in range(0, 261):
        meter.add(float(t), step_at(t))
    # samples every second: the oldest kept one is exactly window_s old
    assert meter.samples[0][0] == 260 - 120
    assert meter.rate() == pytest.approx(
        (step_at(260) - step_at(140)) / 120
    )  # 60 s at 10, 60 s at 30 -> 20
    assert meter.rate() == pytest.approx(20.0)
    for t in range(261, 400):
        meter.add(float(t), step_at(t))
    assert meter.rate() == pytest.approx(30.0)


def test_samples_closer_than_the_resolution_are_skipped():
    meter = RateMeter(start_step=0, window_s=120, min_span_s=10, resolution_s=0.5)
    for i in range(1000):  # called every step, 1000 steps in 10 s
        meter.add(i * 0.01, i)
    assert len(meter.samples) == 20 and [s for _, s in meter.samples][:3] == [0, 50, 100]


def test_plain_line_says_warm_up_then_measuring_then_rate_and_eta():
    clock = FakeClock()
    out = io.StringIO()
    display = PlainProgress(total=3000, stream=out, every_s=5.0, clock=clock)
    cfg = SimpleNamespace(
        experiment_id="SAC_alpha0.2", env_id="Pendulum-v1", seed=0, steps=3000, start_steps=1000
    )
    display.run_started(None, cfg, 0)
    lines = []
    step = 0
    for tick in range(1, 61):  # 1 s per tick: 200 steps/s of warm-up, then 20 steps/s of updates
        clock.t = float(tick)
        step = min(step + 200, 1000) if step < 1000 else step + 20
        display.progress(step)
        lines.extend(out.getvalue().splitlines()[len(lines) + 1 :])
    assert lines[0].startswith(
        "step 1000/3000 (33.3%) | measuring | eta - |"
    )  # t=5: first update at t=5
    assert lines[1].startswith(
        "step 1100/3000 (36.7%) | measuring | eta - |"
    )  # t=10: span 5 s < 10 s
    # t=15: 200 steps in the 10 s since the first update -> 20.0 steps/s, (3000 - 1200) / 20 = 90 s
    assert lines[2].startswith("step 1200/3000 (40.0%) | 20.0 steps/s | eta 0:01:30 |")
    assert lines[-1].startswith("step 2100/3000 (70.0%) | 20.0 steps/s | eta 0:00:45 |")


# ---------------------------------------------------------------------------- the trainer's side

PENDULUM = dict(
    env="Pendulum-v1",
    env_id="Pendulum-v1",
    steps=600,
    start_steps=256,
    batch_size=64,
    hidden=(32, 32),
    threads=1,
    eval_every=200,
    eval_episodes=1,
    save_every=0,
)


class LiveScalarsRecorder(TrainEvents):
    def __init__(self) -> None:
        self.live: list[tuple[int, dict[str, float]]] = []

    def live_scalars(self, step: int, values: dict[str, float]) -> None:
        self.live.append((step, values))


def _live_scalars(tmp_path, name: str, live_refresh_s):
    cfg = resolve_config("sac", alpha=None, **PENDULUM)
    run_dir = tmp_path / name
    (run_dir / "checkpoints").mkdir(parents=True)
    recorder = LiveScalarsRecorder()
    Trainer(cfg, run_dir).run(recorder, live_refresh_s=live_refresh_s)
    return recorder.live


@pytest.mark.slow  # three runs of 600 steps
def test_live_scalars_refresh_by_time_not_every_log_every_steps(tmp_path):
    live = _live_scalars(tmp_path, "fast", 0.0)
    # every update step gets fresh numbers (log_every is 1000, beyond this run's 600 steps)
    assert [step for step, _ in live] == list(range(256, 601))
    alphas = [values["alpha"] for _, values in live]
    assert len(set(alphas)) == len(alphas)  # alpha is learned: every refresh shows a new value
    # an interval that never passes: only the first read-out; no display (None): none at all
    assert len(_live_scalars(tmp_path, "slow", 1e9)) == 1
    assert _live_scalars(tmp_path, "none", None) == []


@pytest.mark.slow  # 800 training steps
def test_resumed_display_shows_the_checkpoint_numbers_at_once_and_agrees_with_the_summary(tmp_path):
    cfg = resolve_config("sac", alpha=None, **PENDULUM)
    first = start_run(cfg, tmp_path, "run", quiet=True, out=lambda *_: None)
    run = first.run_dir
    with open(run / "episodes.csv", newline="") as fh:
        returns = [float(r["return"]) for r in csv.DictReader(fh)]
    with open(run / "evals.csv", newline="") as fh:
        evals = [float(r["mean_return"]) for r in csv.DictReader(fh)]
    out = io.StringIO()
    display = PlainProgress(total=800, stream=out, every_s=1e9)
    result = resume_run(run, {"steps": 800}, quiet=True, extra_events=display, out=lambda *_: None)
    resumed = [line for line in out.getvalue().splitlines() if line.startswith("resumed at step")]
    assert len(resumed) == 1
    line = resumed[0]
    assert f"last100 {sum(returns[-100:]) / len(returns[-100:]):.1f}" in line
    assert f"eval {evals[-1]:.1f} (best {max(evals):.1f})" in line
    scalars = re.search(r"alpha (\S+) \| q_loss (\S+) \| Q (\S+)$", line).groups()
    assert all(math.isfinite(float(v)) for v in scalars)  # numbers, not '-'
    # after the resumed session the live numbers are the summary's
    assert display.status.mean100 == pytest.approx(result.last100)
    assert display.status.best_eval == pytest.approx(result.best_eval)


@pytest.mark.slow  # 700 training steps
def test_a_checkpoint_without_saved_scalars_still_resumes_and_shows_the_rest(tmp_path):
    cfg = resolve_config("sac", alpha=None, **PENDULUM)
    run = start_run(cfg, tmp_path, "run", quiet=True, out=lambda *_: None).run_dir
    meta_path = CheckpointStore(run).resolve("latest") / "meta.json"
    meta = json.loads(meta_path.read_text())
    del meta[
        "latest_scalars"
    ]  # as an earlier version wrote it (meta.json is not among the checksummed files)
    meta_path.write_text(json.dumps(meta))
    out = io.StringIO()
    result = resume_run(
        run,
        {"steps": 700},
        quiet=True,
        extra_events=PlainProgress(700, stream=out, every_s=1e9),
        out=lambda *_: None,
    )
    line = next(
        line for line in out.getvalue().splitlines() if line.startswith("resumed at step 600")
    )
    assert result.step == 700 and "alpha - | q_loss - | Q -" in line
    assert f"last100 {sum(meta['recent_returns']) / len(meta['recent_returns']):.1f}" in line


def test_a_resumed_sweep_run_reports_last100_over_the_checkpoints_episodes_too():
    from redq_cli.sweep.backends import QueueEvents

    sent = []
    events = QueueEvents(SimpleNamespace(put=sent.append), "run")
    events.restored(
        {
            "step": 600,
            "episode": 3,
            "recent_returns": [-300.0, -200.0, -100.0],
            "last_eval": None,
            "best_eval": None,
            "scalars": {},
        }
    )
    events.episode_finished({"return": -50.0})
    events.progress(800)
    kind, name, step, last100, _ = sent[-1]
    assert (kind, name, step) == ("progress", "run", 800) and last100 == pytest.approx(
        (-300 - 200 - 100 - 50) / 4
    )


# ------------------------------------------------------------------------ the rich display's width

LONG_ID = "REDQ_alpha0.05_N10_G20_M2-BipedalWalker-s0"


def _rich_screen(
    width: int, total: int = 200_000, step: int = 5162, measured: bool = True
) -> list[str]:
    """What the live display shows for a run in progress on a terminal `width` columns wide: its
    header, the bar line and the status numbers, rendered as rich renders them."""
    from rich.console import Console

    from redq_cli.train.progress import RichProgress

    screen = io.StringIO()
    console = Console(file=screen, width=width, force_terminal=True, color_system=None)
    clock = FakeClock(100.0)
    display = RichProgress(total, console=console)
    display.clock = clock
    cfg = SimpleNamespace(
        experiment_id=LONG_ID, env_id="BipedalWalker-v3", seed=0, steps=total, start_steps=5000
    )
    display.run_started(None, cfg, 0)
    if measured:  # 20 s of updates at 8.1 steps/s: a rate and an ETA of hours
        for t in range(0, 41):
            clock.t = 100.0 + t / 2
            display.meter.add(clock.t, 5000 + int(8.1 * t / 2))
    scalars = {"alpha": 0.05, "critic_loss": 1234.567, "mean_q": -45.6}
    display.restored(
        {
            "step": step,
            "episode": 12,
            "recent_returns": [-123.456] * 12,
            "last_eval": -98.7,
            "best_eval": -50.1,
            "scalars": scalars,
        }
    )
    display.evaluated({"step": step, "mean_return": -98.7, "std_return": 12.3, "episodes": 5})
    console.print(display.live.renderable)
    return screen.getvalue().splitlines()


@pytest.mark.parametrize("width", [80, 120])
@pytest.mark.parametrize("measured", [False, True], ids=["measuring", "rate"])
def test_the_live_display_fits_the_terminal_and_shows_the_step_total_whole(width, measured):
    lines = _rich_screen(width, measured=measured)
    assert lines and all(len(line) <= width for line in lines), "\n".join(lines)
    bar = next(line for line in lines if "5162/200000" in line)  # the step total, not "5162/200…"
    if measured:
        assert "8.1 steps/s" in bar and re.search(r"eta \d+:\d\d:\d\d", bar), bar
    else:
        assert "measuring" in bar, bar
    status = " | ".join(line.strip() for line in lines[lines.index(bar) + 1 :])
    for number in (
        "ret -123.5",
        "last100 -123.5",
        "eval -98.7 (best -50.1)",
        "alpha 0.050",
        "q_loss 1234.57",
        "Q -45.6",
    ):
        assert number in status, status  # every number whole: lines break only between them
    assert any(line.startswith("eval at step 5162: -98.7 ± 12.3") for line in lines)
    header = " ".join(line for line in lines[: lines.index(bar)] if not line.startswith("eval at"))
    assert header == f"training {LONG_ID} on BipedalWalker-v3 (seed 0) from step 0 to 200000"


def test_a_narrow_terminal_shortens_the_experiment_id_keeping_its_start_and_seed():
    bar80 = next(line for line in _rich_screen(80) if "5162/200000" in line)
    bar120 = next(line for line in _rich_screen(120) if "5162/200000" in line)
    assert bar120.startswith(LONG_ID + " ")  # room enough: the whole id
    shortened = bar80.split()[0]
    assert len(shortened) < len(LONG_ID) and "…" in shortened
    head, tail = shortened.split("…")
    assert LONG_ID.startswith(head) and head.startswith("REDQ_alpha")
    assert LONG_ID.endswith(tail) and tail.endswith("-s0")
