"""The bench scripts' own logic that the package does not test: bf16_learning's verdict and its
sweeps, bench/common.py's same-round timing, floor.py's product recorder (and the work
algo/step_work.py counts, against it), the peers comparison and whole_update's learner names.
The one test module besides test_numerics_pins.py that imports bench/ (tests/test_layers.py holds
the list); what tests and bench share otherwise is in testkit/."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch
from conftest import ROOT
from helpers import ACT, OBS

from redq_cli.algo.config import resolve_config
from redq_cli.cli import main as redq_main

sys.path.insert(0, str(ROOT / "bench"))
import bf16_learning  # noqa: E402
import common  # noqa: E402


def _fake_run(args, precision, seed, returns):
    """A run folder as `redq sweep` names it, with a real config.json and the given episode
    returns."""
    cfg = resolve_config(
        "redq",
        env="Pendulum-v1",
        env_id="Pendulum-v1",
        n_critics=args.N,
        m_subset=args.M,
        utd=args.G,
        seed=seed,
        precision=precision,
    )
    folder = bf16_learning.sweep_folder(args, precision) / f"{cfg.experiment_id}-Pendulum-s{seed}"
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(cfg.to_json()))
    lines = ["step,episode,return,length,time_s"]
    lines += [f"{100 * (i + 1)},{i},{r},100,{i}" for i, r in enumerate(returns)]
    (folder / "episodes.csv").write_text("\n".join(lines) + "\n")


def test_bf16_check_verdict_follows_the_seed_range_rule(tmp_path):
    """match <=> each precision's mean final return lies inside the other's seed range
    (min..max)."""
    args = bf16_learning.parse_args(["--seeds", "0,1", "--last", "2", "--out", str(tmp_path)])
    finals = {
        ("fp32", 0): [0, 10, 20],
        ("fp32", 1): [0, 30, 50],  # last-2 means 15 and 40
        ("bf16", 0): [9, 20, 30],
        ("bf16", 1): [0, 35, 35],
    }  # last-2 means 25 and 35
    for (precision, seed), returns in finals.items():
        _fake_run(args, precision, seed, returns)
    summary = bf16_learning.summarise(args, ["fp32", "bf16"], [0, 1])
    assert summary["runs"]["fp32"]["final_by_seed"] == {0: 15.0, 1: 40.0}
    assert summary["runs"]["fp32"]["mean"] == 27.5 and summary["runs"]["bf16"]["mean"] == 30.0
    assert summary["match"]  # 30 in [15, 40] and 27.5 in [25, 35]

    _fake_run(args, "bf16", 2, [60, 60, 60])
    _fake_run(args, "fp32", 2, [20, 20, 20])
    summary = bf16_learning.summarise(args, ["fp32", "bf16"], [0, 1, 2])
    # bf16 mean (25+35+60)/3 = 40 is inside fp32's 15..40, fp32's (15+40+20)/3 = 25 is inside bf16's
    # 25..60
    assert summary["match"]
    _fake_run(args, "bf16", 3, [90, 90, 90])
    _fake_run(args, "fp32", 3, [20, 20, 20])
    summary = bf16_learning.summarise(args, ["fp32", "bf16"], [0, 1, 2, 3])
    assert (
        summary["bf16_mean_within_fp32_range"] is False and not summary["match"]
    )  # bf16 52.5 > fp32 max 40


def test_bf16_check_final_return_is_the_plain_mean_of_the_last_episodes(tmp_path):
    args = bf16_learning.parse_args(["--seeds", "0", "--last", "3", "--out", str(tmp_path)])
    returns = list(np.random.default_rng(0).normal(size=11))
    _fake_run(args, "fp32", 0, returns)
    record = bf16_learning.runs_by_seed(args, "fp32")[0]
    assert abs(bf16_learning.final_return(record, 3) - float(np.mean(returns[-3:]))) < 1e-12


def test_bf16_check_is_one_redq_sweep_per_precision_that_checkpoints(tmp_path, capsys):
    """Skip / resume / start is the sweep's planning: the script's command is a valid `redq sweep`
    that puts each precision's seeds in <out>/<precision>/ and saves every --save-every steps."""
    args = bf16_learning.parse_args(
        [
            "--env",
            "Pendulum-v1",
            "--seeds",
            "0-1",
            "--steps",
            "3000",
            "--start-steps",
            "500",
            "--save-every",
            "2500",
            "--out",
            str(tmp_path),
        ]
    )
    cmd = bf16_learning.sweep_command(args, "bf16", workers=1)
    assert cmd[1:4] == ["-m", "redq_cli", "sweep"]
    assert (
        cmd[cmd.index("--save-every") + 1] == "2500" and cmd[cmd.index("--precision") + 1] == "bf16"
    )
    assert redq_main([*cmd[3:], "--dry-run", "--no-estimate"]) == 0  # the plan, untimed
    out = capsys.readouterr().out
    assert f"sweep {tmp_path / 'bf16'}: 2 runs (2 start)" in out
    assert (
        "REDQ_alphaauto_N5_G5_M2-Pendulum-s0" in out
        and "REDQ_alphaauto_N5_G5_M2-Pendulum-s1" in out
    )


def test_rotating_rounds_change_the_order_and_speedups_pair_runs_of_one_round():
    order = []
    jobs = {name: (lambda name=name: order.append(name) or 1.0) for name in "abc"}
    results = common.in_rotating_rounds(jobs, 3, after_round=lambda r, res: None)
    assert order == list("abcbcacab") and results == {n: [1.0] * 3 for n in "abc"}
    # same-round ratios 2, 2, 3: median 2; the ratio of the medians (6 / 2) would say 3
    assert common.same_round_speedup([2.0, 6.0, 6.0], [1.0, 3.0, 2.0]) == 2.0


def test_peers_ratios_are_taken_within_each_round_and_every_listed_learner_has_a_recipe():
    import peers
    import peers_worker

    rates = {
        "redq-cli:compiled/sac": [10.0, 20.0, 30.0],
        "sbx/sac": [20.0, 10.0, 30.0],
        "sb3/sac": [5.0, 10.0, 10.0],
        "redq-cli:auto/sac": [40.0, 40.0, 40.0],
    }
    summary = peers.summarise(rates, ["sac"])
    assert summary["redq-cli:compiled vs sbx (sac)"] == {
        "per_round": [0.5, 2.0, 1.0],
        "median": 1.0,
    }
    assert summary["redq-cli:compiled vs sb3 (sac)"]["median"] == 2.0  # ratios 2, 2, 3
    assert summary["redq-cli:auto vs sbx (sac)"]["per_round"] == [2.0, 4.0, 1.333]
    assert "redq-cli:auto vs sb3 (sac)" in summary and len(summary) == 4
    for learner, frameworks in peers.FRAMEWORKS.items():
        for framework in frameworks:
            recipe = peers_worker.LEARNERS[learner].get(framework)
            assert recipe is not None, (learner, framework)


def test_peers_runs_each_learner_on_an_implementation_that_supports_it():
    import peers
    import peers_worker

    for learner, kernels in peers.BEST.items():
        recipe = peers_worker.LEARNERS[learner]["redq-cli"]
        resolve_config(
            recipe["algo"], kernels=kernels, **{k: v for k, v in recipe.items() if k != "algo"}
        )
    plan = peers.worker_plan(
        peers.parse_args(["--learners", "sac,crossq", "--also-auto", "--kernels", "sac=fused"])
    )
    assert plan == [
        ("redq-cli", "sac", "fused"),
        ("redq-cli", "sac", "auto"),
        ("sb3", "sac", "auto"),
        ("sbx", "sac", "auto"),
        ("redq-cli", "crossq", "compiled"),
        ("redq-cli", "crossq", "auto"),
        ("sbx", "crossq", "auto"),
    ]
    with pytest.raises(SystemExit):
        peers.parse_args(["--kernels", "walker=fused"])

    # the nearest peer of REDQ N5 G5: SAC with 5 critics, 5 gradient steps and one policy step per 5
    sbx_redq = peers_worker.LEARNERS["redq-n5-g5"]["sbx"]
    assert (
        sbx_redq["gradient_steps"],
        sbx_redq["policy_delay"],
        sbx_redq["policy_kwargs"]["n_critics"],
    ) == (5, 5, 5)


def test_whole_update_learner_names_carry_run_settings_after_a_plus():
    import whole_update

    assert whole_update.learner_parts("autograd+compile") == ("autograd", {"compile": True})
    assert whole_update.learner_parts("auto+bf16") == ("auto", {"precision": "bf16"})
    assert whole_update.learner_parts("compiled-eager") == ("compiled-eager", {})
    for bad in ("autograd+fast", "jit", "compiled+"):
        with pytest.raises(ValueError):
            whole_update.learner_parts(bad)


def test_an_update_timed_from_outside_changes_the_agent_exactly_as_update_does():
    """bench/phases.py wraps the update's parts (and hooks the critic optimizer) from outside: the
    update's numbers are unchanged, and the clock is read at each part of Algorithm 1, in its
    order."""
    import phases
    from helpers import assert_same_history, small_config, updated_agent

    class Laps:
        def __init__(self):
            self.phases = []

        def lap(self, phase):
            self.phases.append(phase)

    cfg, clock = small_config("redq", utd=3), Laps()

    def timed(agent):
        parts, _ = phases.timed_parts(agent, clock)
        return lambda batches: agent.algorithm.update(agent, batches, parts)

    _, plain = updated_agent(cfg, 2)
    _, timed_history = updated_agent(cfg, 2, update=timed)
    assert_same_history(timed_history, plain)
    one_critic_step = [
        "next actions",
        "target + critic forward",
        "critic backward",
        "adam",
        "polyak",
    ]
    assert clock.phases == 2 * [*cfg.utd * one_critic_step, "policy + alpha"]


def test_compare_variant_names_are_parsed_by_the_same_rule():
    from common import name_and_settings

    compile_setting = {"compile": {"compile": True}}
    assert name_and_settings("bf16+compile", ("fp32", "bf16"), compile_setting) == (
        "bf16",
        {"compile": True},
    )
    assert name_and_settings(" fp32", ("fp32", "bf16"), compile_setting) == ("fp32", {})
    for bad in ("fp16", "fp32+bf16", "bf16+"):
        with pytest.raises(ValueError):
            name_and_settings(bad, ("fp32", "bf16"), compile_setting)


def test_product_recorder_notes_every_matrix_product_and_replay_repeats_them_exactly():
    """bench/floor.py: the products of a forward+backward are recorded with their layouts and FLOPs,
    and the replay dispatches the same products on operands of the same shapes, strides and
    dtypes."""
    from floor import ProductRecorder, record_products, replayer

    from redq_cli.algo.kernels.fused_nets import FusedReluEnsemble

    batch, width = 32, 16
    # as the agent runs it under --kernels fused (the default where it applies); its input is
    # broadcast to the 3 critics (stride 0)
    ensemble = FusedReluEnsemble(3, OBS, ACT, (width,))
    obs, act = torch.randn(batch, OBS), torch.randn(batch, ACT)

    def forward_backward():
        ensemble(obs, act).sum().backward()

    products = record_products(forward_backward)
    names = sorted(str(p.func) for p in products)
    # forward: two baddbmm; backward: dW_out, delta (outer product), dW_1; no input gradient was
    # asked for
    assert names == ["aten.baddbmm.default"] * 2 + ["aten.bmm.default"] * 3
    x_layout = next(p.args[1] for p in products if p.args[1].shape == (3, batch, OBS + ACT))
    assert x_layout.stride[0] == 0
    inp = OBS + ACT
    expected = 2 * 3 * batch * (inp * width + width * 1)  # forward
    expected += (
        2 * 3 * (width * batch * 1 + batch * 1 * width + inp * batch * width)
    )  # dW_out, delta, dW_1
    assert sum(p.flops for p in products) == expected

    replay = replayer(products, torch.device("cpu"))
    recorder = ProductRecorder()
    with recorder:
        replay()
    assert recorder.products == products
    assert len(recorder.seconds) == len(products) and all(
        seconds > 0 for seconds in recorder.seconds
    )


@pytest.mark.parametrize(
    "algo,extra",
    [("sac", {}), ("redq", dict(n_critics=3, utd=2)), ("droq", dict(utd=2)), ("crossq", {})],
)
def test_the_work_counted_from_the_layer_shapes_is_what_a_training_step_dispatches(algo, extra):
    """algo/step_work.py's products (the floor of `redq bench`) against floor.py's recorder on the
    autograd implementation: the same FLOPs per env step (CrossQ over policy_delay env steps)."""
    from floor import record_products

    from redq_cli.algo.step_work import layer_uses, products_of
    from redq_cli.train.bench import BenchLoop, BenchOptions, bench_config

    opts = BenchOptions(
        env="Pendulum-v1",
        prefill=64,
        rss_1m=False,
        threads=1,
        kernels="autograd",
        algo=algo,
        batch_size=16,
        hidden=(24, 12),
        **extra,
    )
    cfg = bench_config(opts)
    loop = BenchLoop(cfg, torch.device("cpu"))
    loop.training_step(loop.agent)
    steps = cfg.policy_delay
    recorded = sum(
        p.flops
        for _ in range(steps)
        for p in record_products(lambda: loop.training_step(loop.agent))
    )
    counted = sum(p.flops for p in products_of(layer_uses(cfg, loop.obs_dim, loop.act_dim)))
    assert recorded == pytest.approx(steps * counted, rel=1e-12)
