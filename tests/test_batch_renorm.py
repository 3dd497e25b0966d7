"""BatchRenorm against a direct float64 computation of its formulas, one critic at a time."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from redq_cli.algo.batch_renorm import BatchRenorm, RenormSettings, renorm_phase

K, B, W = 3, 32, 5  # critics, batch, features


def reference(x, running_mean, running_var, weight, bias, warmed_up: bool, s: RenormSettings):
    """One critic's training-mode output and new running statistics, float64, written from the
    formulas.

    x [B, W]; statistics [W]. r and d are constants (no gradient) as in the authors' code.
    """
    mu = x.mean(0)
    var = ((x - mu) ** 2).mean(0)  # biased: divided by B
    if warmed_up:
        running_std = torch.sqrt(running_var + s.eps)
        r = (torch.sqrt(var + s.eps) / running_std).clamp(1 / s.r_max, s.r_max).detach()
        d = ((mu - running_mean) / running_std).clamp(-s.d_max, s.d_max).detach()
        # (x - (mu - d sqrt(var) / r)) / sqrt(var / r^2 + eps), rearranged
        y = (r * (x - mu) + d * torch.sqrt(var)) / torch.sqrt(var + r**2 * s.eps)
    else:
        y = (x - mu) / torch.sqrt(var + s.eps)
    new_mean = s.momentum * running_mean + (1 - s.momentum) * mu.detach()
    new_var = s.momentum * running_var + (1 - s.momentum) * var.detach()
    return y * weight + bias, new_mean, new_var


def make_layer(settings=RenormSettings(warmup=2), seed=0) -> BatchRenorm:
    torch.manual_seed(seed)
    layer = BatchRenorm(W, (K,), settings)
    with torch.no_grad():
        layer.weight.uniform_(0.5, 1.5)
        layer.bias.normal_()
        layer.running_mean.normal_()
        layer.running_var.uniform_(0.5, 2.0)
    return layer


def batch(seed=1, scale=1.0, shift=0.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(K, B, W, generator=g) * scale + shift


def check_against_reference(layer: BatchRenorm, x: torch.Tensor, warmed_up: bool) -> None:
    s = layer.settings
    state = {k: v.detach().double().clone() for k, v in layer.state_dict().items()}
    x = x.clone().requires_grad_(True)
    layer.zero_grad()
    layer.train()
    y = layer(x)
    upstream = torch.randn_like(y)
    (y * upstream).sum().backward()
    for k in range(K):
        xk = x.detach()[k].double().requires_grad_(True)
        wk = state["weight"][k, 0].clone().requires_grad_(True)
        bk = state["bias"][k, 0].clone().requires_grad_(True)
        y_ref, mean_ref, var_ref = reference(
            xk, state["running_mean"][k, 0], state["running_var"][k, 0], wk, bk, warmed_up, s
        )
        (y_ref * upstream[k].double()).sum().backward()
        torch.testing.assert_close(y[k].double(), y_ref, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(x.grad[k].double(), xk.grad, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(layer.weight.grad[k, 0].double(), wk.grad, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(layer.bias.grad[k, 0].double(), bk.grad, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(
            layer.running_mean[k, 0].double(), mean_ref, rtol=1e-6, atol=1e-6
        )
        torch.testing.assert_close(layer.running_var[k, 0].double(), var_ref, rtol=1e-6, atol=1e-6)


def test_warm_up_is_plain_batch_norm_per_critic():
    layer = make_layer()
    x = batch(scale=3.0, shift=2.0)  # far from the running statistics: renorm would differ a lot
    check_against_reference(layer, x, warmed_up=False)
    # the same numbers as torch's own batch norm, applied to each critic on its own
    layer2 = make_layer()
    y = layer2.train()(x)
    for k in range(K):
        expected = F.batch_norm(
            x[k], None, None, layer2.weight[k, 0], layer2.bias[k, 0], training=True, eps=1e-3
        )
        torch.testing.assert_close(y[k], expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "scale, shift",
    [(1.0, 0.0), (10.0, 0.0), (0.05, 0.0), (1.0, 30.0)],
    ids=["inside-clips", "r-clipped-high", "r-clipped-low", "d-clipped"],
)
def test_after_warm_up_renormalizes_with_clipped_r_and_d(scale, shift):
    layer = make_layer(RenormSettings(warmup=0))
    x = batch(scale=scale, shift=shift)
    with torch.no_grad():
        std = x.var(1, unbiased=False).add(1e-3).sqrt() / layer.running_var[:, 0].add(1e-3).sqrt()
        d = (x.mean(1) - layer.running_mean[:, 0]) / layer.running_var[:, 0].add(1e-3).sqrt()
    if scale == 10.0:
        assert (std > 3).all()
    if scale == 0.05:
        assert (std < 1 / 3).all()
    if shift:
        assert (d.abs() > 5).all()
    check_against_reference(layer, x, warmed_up=True)


def test_renorm_means_r_and_d_correct_batch_norm_towards_the_running_statistics():
    """With a negligible eps: y = (r (x - mu_B) / sigma_B + d) * w + b, the paper's form."""
    s = RenormSettings(warmup=0, eps=1e-12)
    layer = make_layer(s)
    x = batch(scale=1.7, shift=0.4)
    layer.train()
    with torch.no_grad():
        mu, sigma = x.mean(1, keepdim=True), x.var(1, unbiased=False, keepdim=True).sqrt()
        run_std = layer.running_var.sqrt()
        r = (sigma / run_std).clamp(1 / 3, 3)
        d = ((mu - layer.running_mean) / run_std).clamp(-5, 5)
        expected = (r * (x - mu) / sigma + d) * layer.weight + layer.bias
        y = layer(x)
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-5)


def test_running_variance_uses_the_biased_batch_variance():
    layer = BatchRenorm(W, (K,))
    x = batch(scale=2.0)
    layer.train()(x)
    biased, unbiased = x.var(1, unbiased=False, keepdim=True), x.var(1, unbiased=True, keepdim=True)
    torch.testing.assert_close(layer.running_var, 0.99 + 0.01 * biased)
    assert not torch.allclose(layer.running_var, 0.99 + 0.01 * unbiased)
    torch.testing.assert_close(layer.running_mean, 0.01 * x.mean(1, keepdim=True))


def test_warm_up_switches_after_exactly_warmup_training_calls_and_eval_changes_nothing():
    layer = make_layer(RenormSettings(warmup=2))
    x = batch(scale=3.0, shift=2.0)
    check_against_reference(layer, x, warmed_up=False)  # call 0
    check_against_reference(layer, x, warmed_up=False)  # call 1
    before = {k: v.clone() for k, v in layer.state_dict().items()}
    layer.eval()
    y = layer(x)
    for key, value in layer.state_dict().items():
        assert torch.equal(value, before[key]), key  # no statistics, no counter moved
    expected = (x - layer.running_mean) / (
        layer.running_var + 1e-3
    ).sqrt() * layer.weight + layer.bias
    torch.testing.assert_close(y, expected)
    check_against_reference(layer, x, warmed_up=True)  # call 2: renormalizes
    assert int(layer.calls) == 3
    assert renorm_phase(layer) == {"calls": 3, "warmup": 2, "phase": "renorm"}


def test_one_network_is_the_ensemble_of_one():
    """The policy's layer (no leading axis) computes what a one-member ensemble does."""
    single, ensemble = (
        BatchRenorm(W, (), RenormSettings(warmup=1)),
        BatchRenorm(W, (1,), RenormSettings(warmup=1)),
    )
    x = batch()[0]
    for _ in range(3):
        torch.testing.assert_close(single.train()(x), ensemble.train()(x.unsqueeze(0))[0])
    torch.testing.assert_close(single.running_var, ensemble.running_var[0])
    assert int(single.calls) == int(ensemble.calls) == 3
