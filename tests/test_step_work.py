"""One env step's floating-point work counted from the layer shapes (algo/step_work.py), and the
floor `redq bench` prints from it (train/product_floor.py).

The counts are checked against sums written out by hand for two tiny networks (SAC and CrossQ,
every term in a comment), against the parameters of the networks make_agent builds, and (in
test_bench_scripts.py) against the products a real training step dispatches.
"""

from __future__ import annotations

import json

import pytest
import torch
from conftest import redq

from redq_cli.algo.config import PRESETS, resolve_config
from redq_cli.algo.make_agent import make_agent
from redq_cli.algo.step_work import parameter_counts, step_work, total_flops
from redq_cli.train import product_floor
from redq_cli.train.product_floor import floor_report, format_floor


def test_sac_work_by_hand():
    # obs 3, act 1, batch 2, N = M = 2, G = 1; policy 3 -> 4 -> heads 2, critics 4 -> 4 -> 1.
    cfg = resolve_config("sac", hidden=(4,), batch_size=2, start_steps=2)
    work = step_work(cfg, 3, 1)
    # acting, 1 row: products 2 (3*4 + 4*2) = 40, biases 4 + 2
    assert work["acting"] == {"forward": 46, "backward": 0, "optimizer": 0}
    # next actions, G*B = 2 rows: 2*2 (12 + 8) + 2 (4 + 2) = 92; targets and online critics, 2 x 2
    # rows each: 2*2*2 (4*4 + 4*1) + 2*2 (4 + 1) = 180. Backward: dW 160, db 20, dx of the second
    # layer only (the first's input is data) 2*2*2*1*4 = 32. Adam 13 and polyak 3 per critic
    # parameter, 2 x 25.
    assert work["critic steps"] == {
        "forward": 92 + 180 + 180,
        "backward": 160 + 20 + 32,
        "optimizer": 13 * 50 + 3 * 50,
    }
    # policy, 2 rows: forward 92; backward dW 80, db 12, dx of the heads 2*2*2*4 = 32. Critics,
    # weights detached: forward 180, dx of both layers 2*2*2 (4*4 + 1*4) = 160, no dW, no db.
    # Adam: 16 + 10.
    assert work["policy step"] == {"forward": 92 + 180, "backward": 124 + 160, "optimizer": 13 * 26}
    assert total_flops(work) == 46 + 452 + 212 + 800 + 272 + 284 + 338


def test_crossq_work_by_hand():
    # obs 1, act 1, batch 1, N = 2, G = 1, policy delay 2; policy 1 -> 2 -> heads 2, critics
    # 2 -> 2 -> 1; batch renorm on every layer's input (its weight and bias are parameters, so every
    # dx is computed).
    cfg = resolve_config(
        "crossq", hidden=(2,), critic_hidden=(2,), batch_size=1, start_steps=1, policy_delay=2
    )
    work = step_work(cfg, 1, 1)
    # acting: 2 (1*2 + 2*2) + (2 + 2) = 16
    assert work["acting"] == {"forward": 16, "backward": 0, "optimizer": 0}
    # next actions (1 row) 16; the joint pass over 2B = 2 rows: 2*2*2 (2*2 + 2*1) + 2*2 (2 + 1)
    # = 60; backward dW 48, db 12, dx of both layers 48. Adam over 2 x (6 + 3 + renorm 2 (2 + 2));
    # no polyak.
    assert work["critic steps"] == {"forward": 16 + 60, "backward": 108, "optimizer": 13 * 34}
    # every second env step: policy forward 16, backward dW 12 + db 4 + dx 12; critics forward
    # 2*2*1*6 + 2*3 = 30, dx 24; Adam over 4 + 6 + renorm 2 (1 + 2)
    assert work["policy step"] == {
        "forward": (16 + 30) / 2,
        "backward": (28 + 24) / 2,
        "optimizer": 13 * 16 / 2,
    }


@pytest.mark.parametrize("preset", PRESETS)
def test_parameter_counts_are_the_built_networks(preset):
    cfg = resolve_config(preset, hidden=(32, 16), batch_size=8, start_steps=8)
    agent = make_agent(cfg, 5, 2, torch.device("cpu"))
    built = (
        sum(p.numel() for p in agent.policy.parameters()),
        sum(p.numel() for p in agent.critic_ensemble.parameters()),
    )
    assert parameter_counts(cfg, 5, 2) == built


def test_the_floor_at_one_rate_everywhere_is_the_work_over_that_rate(monkeypatch):
    """With every product shape timed at one rate R (seconds per critic's product), the floor is the
    whole work at R, and the measured time a percentage of it."""
    rate = 1e10
    monkeypatch.setattr(
        product_floor,
        "shape_rates",
        lambda shapes, paths, say: {
            (members, m, k, n): {"one path": 2.0 * m * k * n / rate} for members, m, k, n in shapes
        },
    )
    cfg = resolve_config("redq", n_critics=3, utd=2, hidden=(16, 16), batch_size=8, start_steps=8)
    work = total_flops(step_work(cfg, 4, 2))
    floor = floor_report(cfg, 4, 2, measured_s=2 * work / rate)
    assert floor["floor_ms"] == pytest.approx(1e3 * work / rate)
    assert floor["measured_percent_of_floor"] == pytest.approx(200.0)
    assert floor["peak_gflops_per_s"] == pytest.approx(rate / 1e9)
    assert sum(row["gflop_per_env_step"] for row in floor["shapes"]) == pytest.approx(
        floor["product_share"] * floor["gflop_total"]
    )
    text = "\n".join(format_floor(floor))
    assert "200% of the floor" in text and "inductor" in text


def test_redq_bench_reports_the_floor():
    small = [
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "2",
        "--hidden",
        "16,16",
        "--batch-size",
        "32",
        "--threads",
        "1",
        "--no-rss-1m",
        "--json",
    ]
    ran = redq("bench", *small, "--warmup", "1", check=True)
    floor = json.loads(ran.stdout)["floor"]
    assert set(floor["gflop_per_env_step"]) == {"critic steps", "policy step", "acting"}
    assert floor["floor_ms"] > 0 and floor["measured_percent_of_floor"] > 0
    assert {"MKL mm", "oneDNN linear", "oneDNN pointwise"} <= set(floor["paths"])
    assert all(rate > 0 for row in floor["shapes"] for rate in row["gflops_per_s"].values())
    no_floor = redq("bench", *small, "--warmup", "0", "--no-floor", check=True)
    assert "floor" not in json.loads(no_floor.stdout)
