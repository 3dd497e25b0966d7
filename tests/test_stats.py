"""Few-seed statistics (analysis/stats.py) on hand-made numbers, and `redq plot --json` on
hand-written run folders."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import make_run

from redq_cli.analysis import stats

# ---------------------------------------------------------------------------- pure statistics


def test_iqm_drops_a_quarter_of_the_runs_at_each_end():
    values = [10.0, 1.0, 7.0, 3.0, 100.0, 5.0, 2.0, 8.0]
    # sorted 1 2 3 5 7 8 10 100; 8 // 4 = 2 cut at each end -> mean(3, 5, 7, 8)
    assert stats.iqm(values) == pytest.approx((3 + 5 + 7 + 8) / 4)
    # five runs: int(5 * 0.25) = 1 cut at each end -> mean(2, 3, 4); the outlier 1000 has no weight
    assert stats.iqm([4.0, 1000.0, 2.0, 3.0, -50.0]) == pytest.approx(3.0)
    assert stats.iqm([1.0, 2.0]) == pytest.approx(1.5)  # nothing to cut with two runs


def test_one_run_has_no_interval_and_two_give_the_bootstrap_range():
    one = stats.iqm_estimate([np.array([42.0])])
    assert (one.value, one.lo, one.hi, one.n) == (42.0, None, None, 1)
    two = stats.iqm_estimate([np.array([10.0, 30.0])])
    # resampled means of {10, 30} are 10, 20 or 30; each extreme has probability 1/4 > 2.5%
    assert (two.value, two.lo, two.hi, two.n) == (20.0, 10.0, 30.0, 2)


def test_interval_contains_the_estimate_shrinks_with_more_runs_and_is_reproducible():
    rng = np.random.default_rng(3)
    widths = []
    for n in (4, 16, 64):
        e = stats.iqm_estimate([rng.normal(100.0, 20.0, size=n)])
        assert e.lo <= e.value <= e.hi and e.n == n
        widths.append(e.hi - e.lo)
    assert widths[0] > widths[1] > widths[2]
    values = [np.array([1.0, 4.0, 2.0, 8.0])]
    assert stats.iqm_estimate(values) == stats.iqm_estimate(values)  # fixed bootstrap seed


def test_stratified_bootstrap_resamples_each_env_on_its_own():
    low, high = np.array([0.0, 10.0]), np.array([100.0, 200.0])
    # Every stratified resample holds two values of each env, so the pooled IQM (the middle two of
    # four) is (max of the low pair + min of the high pair) / 2: 50 (p 3/16), 55 (9/16), 100 (1/16)
    # or 105 (3/16). Both extremes have probability above 2.5%, so the interval is exactly
    # [50, 105].
    e = stats.iqm_estimate([low, high])
    assert (e.value, e.lo, e.hi, e.n) == (55.0, 50.0, 105.0, 4)
    # Pooling the four runs into one sample instead mixes the envs (e.g. four draws of 0 or 10).
    unstratified = stats.iqm_estimate([np.concatenate([low, high])])
    assert unstratified.lo < 50.0
    # An env with one run is held fixed: its value is in every resample.
    fixed = stats.iqm_estimate([np.array([7.0]), np.array([1.0, 3.0])])
    assert fixed.value == pytest.approx((7 + 1 + 3) / 3) and fixed.lo == pytest.approx(
        (7 + 1 + 1) / 3
    )


def test_probability_of_improvement_known_cases():
    assert stats.probability_of_improvement([5.0, 6.0, 7.0], [1.0, 2.0]) == 1.0
    assert stats.probability_of_improvement([1.0, 2.0], [5.0, 6.0, 7.0]) == 0.0
    assert stats.probability_of_improvement([3.0, 3.0], [3.0]) == 0.5  # ties count half
    # pairs (2,2) tie, (2,2) tie, (3,2) win, (3,2) win -> (0.5 + 0.5 + 1 + 1) / 4
    assert stats.probability_of_improvement([2.0, 3.0], [2.0, 2.0]) == 0.75
    separated = stats.improvement_estimate([(np.array([5.0, 6.0]), np.array([1.0, 2.0, 3.0]))])
    assert (separated.value, separated.lo, separated.hi, separated.n) == (1.0, 1.0, 1.0, 2)
    # averaged over envs: better everywhere in one env, worse everywhere in the other
    mixed = stats.improvement_estimate(
        [(np.array([5.0, 6.0]), np.array([1.0, 2.0])), (np.array([0.0, 1.0]), np.array([3.0, 4.0]))]
    )
    assert (mixed.value, mixed.lo, mixed.hi) == (0.5, 0.5, 0.5)
    single = stats.improvement_estimate([(np.array([2.0]), np.array([1.0]))])
    assert (single.value, single.lo, single.hi) == (1.0, None, None)


def test_normalised_score_is_zero_at_random_and_one_at_the_threshold():
    assert stats.normalise([-200.0, 200.0, 0.0], -200.0, 200.0).tolist() == [0.0, 1.0, 0.5]


def test_reach_counts_runs_that_never_got_there():
    r = stats.summarise_reach([300.0, None, 100.0])
    assert (r.runs, r.reached, r.median, r.first, r.last) == (3, 2, 300.0, 100.0, 300.0)
    # two runs, one never reached: the upper-middle run did not, so there is no median
    r = stats.summarise_reach([100.0, None])
    assert (r.runs, r.reached, r.median, r.first, r.last) == (2, 1, None, 100.0, 100.0)
    r = stats.summarise_reach([None, None])
    assert (r.reached, r.median, r.first) == (0, None, None)
    assert stats.summarise_reach([100.0, 200.0]).median == 150.0


# ---------------------------------------------------------------------------- redq plot --json


def two_phase_run(root, name, high, **kw):
    """100 episodes of return 100, then 100 of `high`: the trailing-100 return at the end is
    `high`."""
    return make_run(root, name, [100.0] * 100 + [float(high)] * 100, ep_len=10, **kw)


def plot_json(capsys, *args) -> dict:
    from redq_cli.cli import main

    code = main(["plot", *map(str, args), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)  # the whole of stdout is one JSON document


def test_plot_json_gives_iqm_improvement_and_steps_to_threshold(tmp_path, capsys):
    study = tmp_path / "study"
    for seed, high in enumerate((150, 250, 300, 350)):
        two_phase_run(study, f"sac{seed}", high, alpha=0.2, seed=seed, hours=2.0)
    for seed, high in enumerate((400, 500)):
        two_phase_run(
            study,
            f"redq{seed}",
            high,
            algo="redq",
            alpha=0.2,
            exp_id="REDQ_alpha0.2_N5_G5_M2",
            seed=seed,
            hours=4.0,
        )
    droq = two_phase_run(
        study, "droq0", 180, algo="droq", alpha=None, exp_id="DROQ_alphaauto", hours=3.0
    )
    status = json.loads((droq / "status.json").read_text())
    status["sessions"] = [
        {"start_step": 0, "machine": {"host": "box", "cpu": "X", "cores": 2, "threads": 1}}
    ]
    (droq / "status.json").write_text(json.dumps(status))
    for run in (
        study.iterdir()
    ):  # training runs, not published records (runs/read_only.py): plot writes here
        if run.is_dir():
            (run / "checkpoints").mkdir(exist_ok=True)

    doc = plot_json(capsys, study)
    assert doc["baseline"] == "SAC_alpha0.2" and doc["metric"] == "train" and doc["smooth"] == 100
    assert (study / "curves-hours.png").read_bytes()[:4] == b"\x89PNG"
    rows = {r["experiment_id"]: r for r in doc["configurations"]}
    sac, redq, droq_row = (
        rows["SAC_alpha0.2"],
        rows["REDQ_alpha0.2_N5_G5_M2"],
        rows["DROQ_alphaauto"],
    )
    assert sac["final_returns"] == [150.0, 250.0, 300.0, 350.0]
    assert sac["iqm"]["value"] == pytest.approx(275.0)  # mean of the middle two
    assert sac["is_baseline"] and sac["improvement"] is None
    assert redq["iqm"] == {"value": 450.0, "lo": 400.0, "hi": 500.0, "n": 2}
    assert redq["improvement"] == {"value": 1.0, "lo": 1.0, "hi": 1.0, "n": 2}  # fully separated
    assert droq_row["iqm"] == {"value": 180.0, "lo": None, "hi": None, "n": 1}
    assert droq_row["improvement"]["value"] == 0.25  # beats one of the four SAC runs
    # Trailing-100 return after episode k > 100 is 100 + (high - 100) (k - 100) / 100; it first
    # reaches the solve threshold 200 at k = 167 (high 250), 150 (300), 140 (350), never for 150:
    # steps = 10 k.
    reach = sac["thresholds"][0]
    assert reach["threshold"] == 200.0
    assert [p["step"] for p in reach["per_run"]] == [None, 1670.0, 1500.0, 1400.0]
    assert reach["steps"] == {
        "runs": 4,
        "reached": 3,
        "median": 1585.0,
        "first": 1400.0,
        "last": 1670.0,
    }
    assert reach["hours"]["median"] == pytest.approx(2.0 * 158.5 / 200)  # 2 h for 200 episodes
    assert droq_row["thresholds"][0]["steps"]["reached"] == 0
    assert droq_row["setups"] == [{"host": "box", "cpu": "X", "cores": 2, "threads": 1}]
    assert doc["pooled"] == []  # one env


def test_plot_eval_metric_several_thresholds_and_another_baseline(tmp_path, capsys, monkeypatch):
    # runs without checkpoints/ are records: plot writes to ./redq-output/, here under tmp_path
    monkeypatch.chdir(tmp_path)
    for seed, evals in enumerate(
        ([(100, 20.0), (200, 60.0), (300, 110.0)], [(100, 70.0), (200, 40.0)])
    ):
        make_run(tmp_path, f"sac{seed}", [0.0] * 3, alpha=0.2, seed=seed, evals=evals)
    make_run(
        tmp_path,
        "redq0",
        [0.0] * 3,
        algo="redq",
        alpha=0.2,
        exp_id="REDQ_alpha0.2_N5_G5_M2",
        evals=[(100, 10.0), (200, 30.0), (300, 45.0)],
    )
    doc = plot_json(
        capsys,
        tmp_path,
        "--metric",
        "eval",
        "--threshold",
        "50",
        "--threshold",
        "100",
        "--baseline",
        "REDQ_alpha0.2_N5_G5_M2",
    )
    rows = {r["experiment_id"]: r for r in doc["configurations"]}
    sac = rows["SAC_alpha0.2"]
    assert sac["final_returns"] == [110.0, 40.0]  # the last evaluation mean of each run
    assert sac["improvement"]["value"] == 0.5  # 110 beats 45, 40 does not
    at50, at100 = sac["thresholds"]
    assert [p["step"] for p in at50["per_run"]] == [200.0, 100.0]
    assert [p["step"] for p in at100["per_run"]] == [300.0, None]
    # From its first reach on, the lowest the curve fell: sac1 reached 50 with 70 and then fell to
    # 40.
    assert [p["lowest_after"] for p in at50["per_run"]] == [60.0, 40.0]
    assert [p["lowest_after"] for p in at100["per_run"]] == [110.0, None]
    assert at100["steps"]["median"] is None and at100["steps"]["reached"] == 1


def test_pooled_rows_normalise_each_env_and_stratify(tmp_path, capsys, monkeypatch):
    # runs without checkpoints/ are records: plot writes to ./redq-output/, here under tmp_path
    monkeypatch.chdir(tmp_path)
    from redq_cli.algo.envs import RANDOM_POLICY_RETURNS

    for seed, final in enumerate((0.0, 100.0)):
        make_run(tmp_path, f"l{seed}", [final], alpha=0.2, seed=seed)
        make_run(tmp_path, f"b{seed}", [final], env_id="BipedalWalker-v3", alpha=0.2, seed=seed)
    doc = plot_json(capsys, tmp_path, "--smooth", "1")
    (row,) = doc["pooled"]
    lunar, walker = (
        RANDOM_POLICY_RETURNS["LunarLander-v3"],
        RANDOM_POLICY_RETURNS["BipedalWalker-v3"],
    )
    expected = [(v - lunar) / (200 - lunar) for v in (0.0, 100.0)] + [
        (v - walker) / (300 - walker) for v in (0.0, 100.0)
    ]
    assert row["envs"] == ["BipedalWalker-v3", "LunarLander-v3"] and row["n"] == 4
    assert sorted(row["final_returns"]) == pytest.approx(sorted(expected))
    middle = sorted(expected)[1:3]
    assert row["iqm"]["value"] == pytest.approx(np.mean(middle))
    assert doc["normalisation"]["LunarLander-v3"] == {"random_policy": lunar, "solved": 200}


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--baseline", "SAC_alpha9"], "--baseline 'SAC_alpha9' is not among"),
        (["--threshold", "nan"], "--threshold must be a finite"),
        (["--json", "--markdown"], "pick one"),
    ],
)
def test_plot_statistics_bad_input_is_one_line_exit_2(tmp_path, capsys, args, fragment):
    from redq_cli.cli import main

    run = make_run(tmp_path, "r", [1.0, 2.0])
    code = main(["plot", str(run), *args])
    err = capsys.readouterr().err
    assert code == 2, err
    assert fragment in err and "Traceback" not in err
