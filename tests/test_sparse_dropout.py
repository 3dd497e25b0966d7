"""`--kernels sparse-dropout` (algo/kernels/sparse_dropout.py): DroQ's masks drawn as dropped
positions.

- the positions' law: each unit dropped with probability p, independently (binomial tests on the
  count, on pairs of neighbours and on the two halves of a mask);
- the layer given its mask is F.dropout's arithmetic, forward and backward, exactly;
- a DroQ agent on it computes, update for update, what the autograd reference computes when the
  reference's dropout is handed the same masks (the draws come from a generator of the test's own,
  so both agents consume the global stream alike for everything else).
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from helpers import assert_same_history, updated_agent
from scipy import stats

from redq_cli.algo.config import resolve_config
from redq_cli.algo.kernels import resolve_kernels
from redq_cli.algo.kernels.sparse_dropout import (
    SparseDropoutEnsemble,
    ZeroAtPositions,
    dropped_positions,
    keep_scale,
)
from redq_cli.errors import ConfigError


@pytest.mark.parametrize("p", [0.01, 0.2])
def test_each_unit_is_dropped_with_probability_p_independently(p):
    g = torch.Generator().manual_seed(3)
    numel, masks = 4000, 50
    dropped = torch.zeros(masks, numel, dtype=torch.bool)
    for m in range(masks):
        positions = dropped_positions(numel, p, g)
        assert (
            torch.all(positions[1:] > positions[:-1])
            and 0 <= int(positions[0])
            and int(positions[-1]) < numel
        )
        dropped[m, positions] = True
    alpha = 1e-4  # each test is wrong about once in 10^4 seeds; the seed is fixed
    assert stats.binomtest(int(dropped.sum()), dropped.numel(), p).pvalue > alpha
    both = (dropped[:, 1:] & dropped[:, :-1]).sum()  # neighbours: independent gaps give p^2
    assert stats.binomtest(int(both), masks * (numel - 1), p * p).pvalue > alpha
    first, second = int(dropped[:, : numel // 2].sum()), int(dropped[:, numel // 2 :].sum())
    assert stats.binomtest(first, first + second, 0.5).pvalue > alpha


def test_a_mask_longer_than_one_draw_of_gaps_continues_them():
    g = torch.Generator().manual_seed(0)
    dropped = torch.zeros(100, 2000, dtype=torch.bool)
    for m in range(100):
        positions = dropped_positions(
            2000, 0.05, g, chunk=7
        )  # about 100 dropped: fifteen draws of 7 gaps
        assert torch.all(positions[1:] > positions[:-1]) and int(positions[-1]) < 2000
        dropped[m, positions] = True
    assert stats.binomtest(int(dropped.sum()), dropped.numel(), 0.05).pvalue > 1e-4
    assert (
        stats.binomtest(int(dropped[:, -500:].sum()), 100 * 500, 0.05).pvalue > 1e-4
    )  # the end is reached


def test_the_layer_given_its_mask_is_f_dropouts_arithmetic():
    p = 0.01
    x = torch.randn(2, 64, 32, requires_grad=True)
    positions = dropped_positions(x.numel(), p, torch.Generator().manual_seed(1))
    mask = torch.ones(x.numel())
    mask[positions] = 0.0
    noise = mask.view_as(x).div_(
        1 - p
    )  # F.dropout on a CPU: bernoulli(1 - p), div_(1 - p), input * noise
    reference = x * noise
    mine = ZeroAtPositions.apply(x, positions, keep_scale(p))
    torch.testing.assert_close(mine, reference, rtol=0, atol=0)
    upstream = torch.randn_like(x)
    (g_ref,) = torch.autograd.grad(reference, x, upstream)
    (g_mine,) = torch.autograd.grad(mine, x, upstream)
    torch.testing.assert_close(g_mine, g_ref, rtol=0, atol=0)


def droq_cfg(kernels: str):
    return resolve_config(
        "droq", utd=3, hidden=(32, 32), batch_size=64, start_steps=64, kernels=kernels
    )


def run_droq(kernels: str, updates: int = 3) -> list[dict[str, torch.Tensor]]:
    """helpers.updated_agent's history of a test-size DroQ on `kernels`."""
    agent, history = updated_agent(droq_cfg(kernels), updates)
    if kernels == "sparse-dropout":
        assert type(agent.critic_ensemble) is SparseDropoutEnsemble is type(agent.target_ensemble)
    return history


def test_droq_on_sparse_masks_is_the_reference_given_the_same_masks(monkeypatch):
    monkeypatch.setattr(SparseDropoutEnsemble, "generator", torch.Generator().manual_seed(7))
    mine = run_droq("sparse-dropout")
    same_masks = torch.Generator().manual_seed(7)
    calls = []

    def dropout_with_the_same_mask(
        x, p, training
    ):  # F.dropout's CPU arithmetic on the sparse draw's mask
        calls.append(x.shape)
        mask = torch.ones(x.numel(), dtype=x.dtype)
        mask[dropped_positions(x.numel(), p, same_masks)] = 0.0
        return x * mask.view_as(x).div_(1 - p)

    monkeypatch.setattr(F, "dropout", dropout_with_the_same_mask)
    reference = run_droq("autograd")
    assert len(calls) == 3 * (
        3 * 2 * 2 + 2
    )  # updates x (G critic steps x 2 passes + the policy's) x layers
    assert_same_history(mine, reference)  # bit for bit, and the reference learned


def test_the_global_stream_drives_the_masks_and_differs_from_autograds_draws():
    first, again, autograd = (
        run_droq("sparse-dropout", 1),
        run_droq("sparse-dropout", 1),
        run_droq("autograd", 1),
    )
    assert torch.equal(
        first[0]["critics.weights.0"], again[0]["critics.weights.0"]
    )  # seeded: reproducible
    assert not torch.equal(first[0]["critics.weights.0"], autograd[0]["critics.weights.0"])


@pytest.mark.parametrize("preset", ["sac", "redq", "crossq"])
def test_configs_without_dropout_are_refused(preset):
    with pytest.raises(
        ConfigError, match="--kernels sparse-dropout cannot run this configuration: .*no dropout"
    ):
        resolve_config(preset, kernels="sparse-dropout")


def test_it_is_asked_for_by_name_only():
    assert resolve_kernels(droq_cfg("auto")).ran == "autograd"
    assert resolve_kernels(droq_cfg("sparse-dropout")).record() == {
        "asked": "sparse-dropout",
        "ran": "sparse-dropout",
        "why": "asked for with --kernels sparse-dropout",
    }
