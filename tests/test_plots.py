"""`redq plot`: the maths against hand computations, and the figures on synthetic run folders."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import redq
from helpers import make_run

from redq_cli.analysis import curves, plots
from redq_cli.analysis.listing import load_runs

# ------------------------------------------------------------------ pure maths


def test_trailing_mean_matches_hand_computation():
    assert np.allclose(curves.trailing_mean([1, 2, 3, 4, 5], 2), [1, 1.5, 2.5, 3.5, 4.5])
    assert np.allclose(
        curves.trailing_mean([1, 2, 3, 4, 5], 100), [1, 1.5, 2, 2.5, 3]
    )  # fewer than 100 so far
    assert np.allclose(curves.trailing_mean([4, 0, 8], 1), [4, 0, 8])


def test_hold_on_grid_is_nan_outside_the_run():
    out = curves.hold_on_grid([10, 20, 30], [1, 2, 3], [0, 10, 15, 20, 30, 35])
    assert np.isnan(out[0]) and np.isnan(out[-1])
    assert out[1:5].tolist() == [1, 1, 2, 3]


def test_common_grid_spans_all_runs():
    grid = curves.common_grid([np.array([10, 20, 30]), np.array([20, 50])], 5)
    assert grid.tolist() == [10, 20, 30, 40, 50]


def test_unequal_runs_average_only_where_they_have_data():
    a = (np.array([100, 200, 300, 400]), np.array([0.0, 10, 20, 30]))
    b = (np.array([100, 200]), np.array([10.0, 30]))
    curve = curves.aggregate([a, b], grid=np.array([100, 200, 300, 400]), band="std")
    assert curve.mean.tolist() == [5, 20, 20, 30]
    assert curve.count.tolist() == [2, 2, 1, 1]
    # std band of two runs: ddof=1 -> |a-b|/sqrt(2); one run: zero width
    assert np.allclose(curve.hi - curve.mean, [10 / np.sqrt(2), 20 / np.sqrt(2), 0, 0])


def test_bootstrap_band_of_two_values_is_their_range_and_reproducible():
    samples = np.array([[1.0, 5.0, 7.0], [3.0, 5.0, np.nan]])
    lo, hi = curves.bootstrap_mean_ci(samples)
    # Resampled means of {1, 3} are 1, 2 or 3; with 2000 draws both extremes occur beyond the 2.5%
    # tails.
    assert (lo[0], hi[0]) == (1.0, 3.0)
    assert (lo[1], hi[1]) == (5.0, 5.0)  # identical seeds: no width
    assert (lo[2], hi[2]) == (7.0, 7.0)  # a single seed: its value
    lo2, hi2 = curves.bootstrap_mean_ci(samples)
    assert np.array_equal(lo, lo2) and np.array_equal(hi, hi2)


def test_bootstrap_ci_agrees_with_the_normal_approximation_for_many_seeds():
    values = np.random.default_rng(1).normal(10.0, 2.0, size=400)
    lo, hi = curves.bootstrap_mean_ci(values[:, None])
    half = 1.96 * values.std(ddof=1) / np.sqrt(len(values))
    assert lo[0] < values.mean() < hi[0]
    assert abs((hi[0] - lo[0]) / 2 - half) / half < 0.1


def test_first_crossing():
    assert curves.first_crossing([100, 200, 300], [150, 200, 250], 200) == 200
    assert curves.first_crossing([100, 200], [1, 2], 200) is None


# ------------------------------------------------------------------ synthetic run folders


def test_plotted_mean_equals_hand_computation(tmp_path):
    i = np.arange(1, 11)
    make_run(tmp_path, "s0", i * 1.0, seed=0)
    make_run(tmp_path, "s1", i * 3.0, seed=1)
    groups = plots.group_runs(load_runs([tmp_path]))
    curves = plots.plot_curves(
        groups, tmp_path / "c.png", "train", "steps", smooth=2, band="ci", points=10
    )
    curve = curves["LunarLander-v3"]["SAC_alpha0.05"]
    # window 2: run0 -> 1, 1.5, 2.5, ...; run1 -> 3, 4.5, 7.5, ...; grid = the episode ends
    # 100..1000
    smoothed0 = np.r_[1.0, (i[1:] + i[:-1]) / 2]
    expected = (smoothed0 + 3 * smoothed0) / 2
    assert np.allclose(curve.grid, i * 100)
    assert np.allclose(curve.mean, expected)
    assert np.allclose(curve.lo, smoothed0) and np.allclose(
        curve.hi, 3 * smoothed0
    )  # two seeds: their range
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_metric_and_time_axis(tmp_path):
    make_run(tmp_path, "s0", [0.0] * 4, seed=0, hours=2.0, evals=[(200, 10.0), (400, 30.0)])
    make_run(tmp_path, "s1", [0.0] * 4, seed=1, hours=2.0, evals=[(200, 20.0), (400, 50.0)])
    groups = plots.group_runs(load_runs([tmp_path]))
    curve = plots.plot_curves(
        groups, tmp_path / "e.svg", "eval", "time", smooth=1, band="std", points=2
    )["LunarLander-v3"]["SAC_alpha0.05"]
    assert np.allclose(
        curve.grid, [1.0, 2.0]
    )  # hours: step 200 of 400 after 2 h of training is 1 h
    assert np.allclose(curve.mean, [15.0, 40.0])
    assert "<svg" in (tmp_path / "e.svg").read_text()[:2000]


def test_training_time_bars_and_ratio_to_sac_with_the_same_alpha(tmp_path):
    make_run(tmp_path, "a", [0.0], algo="sac", alpha=0.05, hours=1.0)
    make_run(tmp_path, "b", [0.0], algo="sac", alpha=0.2, hours=2.0, seed=0)
    make_run(tmp_path, "c", [0.0], algo="sac", alpha=0.2, hours=4.0, seed=1)
    make_run(
        tmp_path, "d", [0.0], algo="redq", alpha=0.2, exp_id="REDQ_alpha0.2_N5_G5_M2", hours=9.0
    )
    make_run(
        tmp_path, "e", [0.0], algo="redq", alpha=0.5, exp_id="REDQ_alpha0.5_N5_G5_M2", hours=7.0
    )
    groups = plots.group_runs(load_runs([tmp_path]))
    bars = plots.plot_hours(groups, tmp_path / "t.pdf", band="std")["LunarLander-v3"]
    assert bars["SAC_alpha0.2"] == (3.0, 1.0)
    assert bars["REDQ_alpha0.2_N5_G5_M2"] == (9.0, 3.0)  # 9 h / the 3 h of SAC alpha=0.2
    mean_sac = (1.0 + 2.0 + 4.0) / 3  # no SAC with alpha 0.5: compared with all SAC runs
    assert bars["REDQ_alpha0.5_N5_G5_M2"][1] == pytest.approx(7.0 / mean_sac)
    assert list(bars)[:2] == ["SAC_alpha0.05", "SAC_alpha0.2"]  # Table 1 order
    assert (tmp_path / "t.pdf").read_bytes()[:4] == b"%PDF"


def test_plot_cli_summary_table_and_cut_off_line(tmp_path):
    sweep = tmp_path / "sweep"
    i = np.arange(1, 11)
    make_run(sweep, "s0", 30.0 * i, seed=0, hours=1.0)
    make_run(sweep, "s1", 40.0 * i, seed=1, hours=3.0)
    make_run(sweep, "b0", -10.0 * i, env_id="BipedalWalker-v3", seed=0)
    with open(sweep / "s1" / "episodes.csv", "a") as fh:
        fh.write("1100,11,99")  # a run killed mid-write
    out = tmp_path / "figs" / "fig.png"
    proc = redq("plot", sweep, "--out", out, "--smooth", "1", "--markdown", check=True)
    assert out.exists() and (tmp_path / "figs" / "fig-time.png").exists()
    assert (tmp_path / "figs" / "fig-hours.png").exists()
    assert "skipped 1 incomplete row" in proc.stderr and "s1/episodes.csv" in proc.stderr
    lines = [line for line in proc.stdout.splitlines() if "LunarLander-v3" in line]
    assert len(lines) == 1, proc.stdout
    cells = [c.strip() for c in lines[0].strip("|").split("|")]
    # final return: mean(300, 400); 95% bootstrap CI of two seeds = their range (and so is the
    # IQM's); solved (>= 200) at step 700 (seed 0: 210) and 500 (seed 1: 200) -> median 600, after
    # 0.7 h (7 of 10 episodes of 1 h) and 1.5 h (5 of 10 of 3 h); hours mean 2 ± std sqrt(2); no
    # machine recorded in these folders
    assert cells[1:] == [
        "SAC_alpha0.05",
        "2",
        "350.0 [300.0, 400.0] n=2 (= range)",
        "350.0 [300.0, 400.0] n=2 (= range)",
        "600 (500–700) 2/2 @ 200",
        "1.10 h (0.70 h–1.50 h) 2/2",
        "2.00 ± 1.41",
        "? @ ?",
    ]
    assert "BipedalWalker-v3" in proc.stdout and "not reached (0/1) @ 300" in proc.stdout


def test_summary_names_the_cpu_of_each_machine():
    from redq_cli.analysis.summary_table import setup_label

    xeon = {"threads": 1, "host": "vm", "cpu": "Intel Xeon", "cores": 2}
    assert setup_label(xeon) == "1 @ vm (Intel Xeon)"
    assert setup_label({**xeon, "cpu": "AMD EPYC"}) != setup_label(xeon)
    assert setup_label({"threads": None, "host": None, "cpu": None}) == "? @ ?"


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["{missing}"], "does not exist"),
        (["{empty}"], "no run folders"),
        (["{run}", "--out", "{tmp}/x.gif"], "must end in .png, .svg or .pdf"),
        (["{run}", "--metric", "eval"], "no run has evaluations"),
        (["{run}", "--band", "iqr"], "--band must be ci or std"),
        (["{run}", "--env", "bipedal"], "no runs of BipedalWalker-v3"),
    ],
)
def test_plot_bad_input_is_one_line_exit_2(tmp_path, capsys, args, fragment):
    from redq_cli.cli import main

    (tmp_path / "empty").mkdir()
    run = make_run(tmp_path, "r", [1.0, 2.0])
    fill = {"missing": tmp_path / "nope", "empty": tmp_path / "empty", "run": run, "tmp": tmp_path}
    code = main(["plot", *[a.format(**fill) for a in args]])
    err = capsys.readouterr().err
    assert code == 2, err
    assert fragment in err and "Traceback" not in err


# ------------------------------------------------------------------ the band drawn, the curve's end


def test_band_caption_describes_only_the_band_drawn():
    assert curves.band_caption("ci", [1]) == "one run, no band"
    assert curves.band_caption("ci", [1, 1]) == "one run per configuration, no band"
    assert (
        curves.band_caption("ci", [3, 3])
        == "mean over seeds; shaded: 95% bootstrap CI of the mean over 3 seeds"
    )
    assert (
        curves.band_caption("std", [2, 5, 1])
        == "mean over seeds; shaded: ±1 std over 2-5 seeds; none for one-seed configurations"
    )
    assert curves.band_caption("ci", [2], "error bars") == (
        "mean over seeds; error bars: 95% bootstrap CI over 2 seeds (for 2 seeds: their range)"
    )


def _figures(monkeypatch) -> list:
    saved = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: saved.append(fig))
    return saved


def test_one_run_draws_no_band_and_its_subtitle_says_so(tmp_path, monkeypatch):
    saved = _figures(monkeypatch)
    make_run(tmp_path / "one", "s0", np.arange(1.0, 11.0), seed=0)
    groups = plots.group_runs(load_runs([tmp_path / "one"]))
    plots.plot_curves(groups, tmp_path / "c.png", "train", "steps", smooth=2, band="ci", points=10)
    plots.plot_hours(groups, tmp_path / "t.png", band="ci")
    curve_fig, hours_fig = saved
    assert not curve_fig.axes[0].collections  # no fill_between
    assert (
        "one run, no band" in curve_fig._suptitle.get_text()
        and "shaded" not in curve_fig._suptitle.get_text()
    )
    assert "one run, no band" in hours_fig._suptitle.get_text()
    make_run(tmp_path / "two", "s0", np.arange(1.0, 11.0), seed=0)
    make_run(tmp_path / "two", "s1", np.arange(2.0, 12.0), seed=1)
    plots.plot_curves(
        plots.group_runs(load_runs([tmp_path / "two"])),
        tmp_path / "c.png",
        "train",
        "steps",
        smooth=2,
        band="ci",
        points=10,
    )
    assert len(saved[-1].axes[0].collections) == 1
    assert "shaded: 95% bootstrap CI of the mean over 2 seeds" in saved[-1]._suptitle.get_text()


def test_curves_reach_the_step_the_run_got_to(tmp_path):
    short = make_run(
        tmp_path, "s0", [1.0, 2.0, 3.0, 4.0, 5.0], seed=0, hours=1.0
    )  # last episode ends at step 500
    (short / "status.json").write_text(
        json.dumps({"state": "interrupted", "step": 730, "steps": 1000, "train_time_s": 5400})
    )
    make_run(tmp_path, "s1", [2.0] * 10, seed=1)  # episodes to step 1000
    runs = {r.name: r for r in load_runs([tmp_path])}
    x, y = curves.run_series(runs["s0"], "train", "steps", 1)
    assert x[-2:].tolist() == [500, 730] and y[-2:].tolist() == [
        5.0,
        5.0,
    ]  # held from the last episode on
    x, y = curves.run_series(runs["s0"], "train", "time", 1)
    assert x[-1] == pytest.approx(1.5) and y[-1] == 5.0  # 5400 s of training
    assert curves.extend_to_end(np.array([1.0, 2.0]), np.array([3.0, 4.0]), 2.0)[0].tolist() == [
        1.0,
        2.0,
    ]
    curve = plots.plot_curves(
        plots.group_runs(list(runs.values())),
        tmp_path / "c.png",
        "train",
        "steps",
        smooth=1,
        band="std",
        points=10,
    )["LunarLander-v3"]["SAC_alpha0.05"]
    at_700 = np.searchsorted(curve.grid, 700)  # grid 100, 200, ..., 1000
    assert curve.count[at_700] == 2 and curve.mean[at_700] == pytest.approx((5.0 + 2.0) / 2)
    assert curve.count[-1] == 1  # past step 730 only the longer run has data


def test_equal_hours_draw_no_zero_width_error_bar_and_a_far_solved_line_moves_to_the_title(
    tmp_path, monkeypatch
):
    """On the rate clock every run of one budget has the same hours: Figure 4 draws no error bar of
    width zero and says why. A solved line far above every curve would crush them: the title names
    it."""
    saved = _figures(monkeypatch)
    make_run(tmp_path, "s0", np.arange(1.0, 11.0), seed=0, hours=1.0)
    make_run(tmp_path, "s1", np.arange(2.0, 12.0), seed=1, hours=1.0)
    groups = plots.group_runs(load_runs([tmp_path]))
    plots.plot_hours(groups, tmp_path / "t.png", band="ci")
    hours_fig = saved[-1]
    assert (
        "no error bars: the runs of each configuration have the same hours"
        in hours_fig._suptitle.get_text()
    )

    def error_bars(fig) -> int:
        (bars,) = [c for c in fig.axes[0].containers if hasattr(c, "errorbar")]
        segments = bars.errorbar.lines[2][0].get_segments()
        return sum(seg.size > 0 and np.isfinite(seg).all() for seg in segments)

    assert error_bars(hours_fig) == 0
    make_run(tmp_path / "spread", "s0", np.arange(1.0, 11.0), seed=0, hours=1.0)
    make_run(tmp_path / "spread", "s1", np.arange(2.0, 12.0), seed=1, hours=2.0)
    plots.plot_hours(
        plots.group_runs(load_runs([tmp_path / "spread"])), tmp_path / "t2.png", band="ci"
    )
    assert error_bars(saved[-1]) == 1 and "over 2 seeds" in saved[-1]._suptitle.get_text()
    plots.plot_curves(groups, tmp_path / "c.png", "train", "steps", smooth=2, band="ci", points=10)
    ax = saved[-1].axes[0]
    assert "(solved at 200, above every curve)" in ax.get_title()  # returns 1..12, solved at 200
    assert all(line.get_ydata()[0] != 200 for line in ax.get_lines())
    legend = ax.get_legend()
    assert legend.get_bbox_to_anchor().x0 > ax.bbox.x1 - 1  # the legend sits right of the axes
