"""The helpers that replaced logic written in several places: H:MM:SS, the last-100 mean,
never-overwrite names, the sweep overview's rate. Each is checked against a hand computation; the
callers' own tests cover the rest."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from redq_cli.analysis.curves import trailing_mean
from redq_cli.formatting import format_optional, hms, now_iso, parse_iso
from redq_cli.returns import RETURN_WINDOW, recent_mean
from redq_cli.runs.durable import numbered_path
from redq_cli.runs.folders import unique_run_dir
from redq_cli.sweep.view import OverviewRow


@pytest.mark.parametrize(
    "seconds, text",
    [
        (0, "0:00:00"),
        (3.2, "0:00:03"),
        (59.6, "0:01:00"),
        (3599, "0:59:59"),
        (3661, "1:01:01"),
        (90_000, "25:00:00"),
        (None, "-"),
    ],
)
def test_hms_reads_like_the_report_captions(seconds, text):
    assert hms(seconds) == text


def test_format_optional_fixes_floats_and_prints_the_rest():
    assert [format_optional(v) for v in (None, 2.25, 3, "x")] == ["-", "2.2", "3", "x"]
    assert format_optional(1 / 3, 3) == "0.333"


def test_recent_mean_is_the_mean_of_the_last_window_returns():
    rng = np.random.default_rng(0)
    returns = rng.normal(size=250).tolist()
    assert RETURN_WINDOW == 100
    assert recent_mean(returns) == pytest.approx(sum(returns[-100:]) / 100, abs=1e-12)
    assert recent_mean(returns[:7]) == pytest.approx(
        sum(returns[:7]) / 7, abs=1e-12
    )  # fewer than 100: all of them
    assert recent_mean([]) is None
    # the newest point of the smoothed curve `redq plot` draws
    assert recent_mean(returns) == pytest.approx(
        trailing_mean(returns, RETURN_WINDOW)[-1], abs=1e-9
    )


def test_numbered_path_never_names_what_exists(tmp_path):
    (tmp_path / "clip.mp4").write_bytes(b"")
    (tmp_path / "clip-1.mp4").write_bytes(b"")
    assert numbered_path(tmp_path, "clip", ".mp4") == tmp_path / "clip-2.mp4"
    assert numbered_path(tmp_path, "other", ".mp4") == tmp_path / "other.mp4"
    # a run name with dots keeps them all: the number goes at the end
    assert unique_run_dir(tmp_path, "REDQ_alpha0.2_N5-s0") == tmp_path / "REDQ_alpha0.2_N5-s0"
    assert unique_run_dir(tmp_path, "REDQ_alpha0.2_N5-s0") == tmp_path / "REDQ_alpha0.2_N5-s0-1"
    assert (tmp_path / "REDQ_alpha0.2_N5-s0-1").is_dir()


def test_sweep_overview_rate_is_measured_over_the_last_minute():
    row = OverviewRow("run", steps=10_000)
    assert row.rate is None and row.eta_s is None
    row.update(0, None, at=0.0)  # fast warm-up: 5000 steps in the first 10 s
    row.update(5000, None, at=10.0)
    for t in range(20, 201, 10):  # then 10 steps/s
        row.update(5000 + 10 * (t - 10), 1.5, at=float(t))
    # only the last minute (plus the one sample just older) counts: the warm-up no longer skews it
    assert row.rate == pytest.approx(10.0)
    assert row.eta_s == pytest.approx((10_000 - row.step) / 10.0)
    assert row.last100 == 1.5


def test_timestamps_are_utc_iso_8601_with_z_and_the_older_forms_still_read():
    stamp = now_iso()
    assert stamp.endswith("Z") and parse_iso(stamp).utcoffset() == dt.timedelta(0)
    assert abs((parse_iso(stamp) - dt.datetime.now(dt.timezone.utc)).total_seconds()) < 5
    same_instant = dt.datetime(2026, 12, 15, 21, 30, tzinfo=dt.timezone.utc)
    for old in (
        "2026-12-15T21:30:00+00:00",  # run files before the Z
        "2026-12-15T22:30:00+0100",  # a sweep's manifest.json (local time, strftime %z)
        "2026-12-15T21:30:00Z",
    ):
        assert parse_iso(old) == same_instant, old
    with pytest.raises(ValueError):
        parse_iso("yesterday")
