"""`--kernels fastest-matmul` (algo/kernels/matmul_path.py, fastest_matmul.py): each product
shape on oneDNN or MKL, whichever a short measurement finds faster, under autograd's backward.

- Each path computes the reference product and its gradients (oneDNN within fp32 rounding, MKL bit
  for bit), for every combination of gradients and a broadcast (stride-0) ensemble input.
- The whole update on every preset, with every shape forced onto oneDNN, agrees with the autograd
  implementation after every update (losses, gradients, weights, Adam's state, log alpha; the
  tolerance of tests/test_kernels.py); forced onto MKL it is bit-identical.
- The measurement decides, ties go to MKL, each shape is measured once, the choices are cached per
  CPU kind and torch version (another kind's file, a damaged file or a link is no cache), and the
  measurement leaves the run's random stream alone.
- The name is recorded in status.json and kept by a plain resume.
"""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F
from conftest import only_run, redq
from helpers import assert_same_history, small_config, updated_agent

from redq_cli.algo.config import PRESETS, ConfigError
from redq_cli.algo.kernels import matmul_path, resolve_kernels
from redq_cli.algo.kernels.matmul_path import (
    BATCHED,
    LINEAR,
    MATMUL_PATHS_FILE,
    FastestProducts,
    Shape,
    choose,
    measure_paths,
    read_choices,
    write_choices,
)
from redq_cli.algo.nets import TORCH_PRODUCTS
from redq_cli.cpu_kind import cpu_kind

FP32_TOL = dict(rtol=1e-5, atol=1e-6)  # tests/test_kernels.py's: other rounding, same update
UPDATES = 4
GRADS = [(True, True), (True, False), (False, True), (False, False)]


@pytest.fixture(autouse=True)
def own_cache(tmp_path, monkeypatch):
    """Every test measures into its own cache folder, never the user's."""
    monkeypatch.setenv("REDQ_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / MATMUL_PATHS_FILE


def forced(path: str):
    """A measurement that finds `path` faster, whatever the shape."""
    seconds = {"mkl": 1.0, "onednn": 2.0} if path == "mkl" else {"mkl": 2.0, "onednn": 1.0}
    return lambda shape: seconds


def grads_of(y, inputs):
    wanted = [t for t in inputs if t.requires_grad]
    g = torch.randn(y.shape, generator=torch.Generator().manual_seed(1))
    return (y, *torch.autograd.grad(y, wanted, g)) if wanted else (y,)


@pytest.mark.parametrize("weight_grad,input_grad", GRADS)
def test_both_paths_compute_the_linear_product_and_its_gradients(weight_grad, input_grad):
    x = torch.randn(37, 19).requires_grad_(input_grad)
    w = torch.randn(23, 19).requires_grad_(weight_grad)
    b = torch.randn(23).requires_grad_(weight_grad)
    reference = grads_of(F.linear(x, w, b), (x, w, b))
    got = grads_of(LINEAR["onednn"](x, w, b), (x, w, b))
    torch.testing.assert_close(got, reference, **FP32_TOL)
    for got, expected in zip(grads_of(LINEAR["mkl"](x, w, b), (x, w, b)), reference):
        assert torch.equal(got, expected)


@pytest.mark.parametrize("broadcast", [False, True])
@pytest.mark.parametrize("weight_grad,input_grad", GRADS)
def test_both_paths_compute_the_ensembles_batched_product_and_its_gradients(
    weight_grad, input_grad, broadcast
):
    """[K, B, in] @ [K, in, out] + [K, 1, out]; broadcast: one [B, in] input for all K critics."""
    leaf = torch.randn(29, 11) if broadcast else torch.randn(3, 29, 11)
    leaf.requires_grad_(input_grad)
    x = leaf.expand(3, 29, 11)
    w = torch.randn(3, 11, 17).requires_grad_(weight_grad)
    b = torch.randn(3, 1, 17).requires_grad_(weight_grad)
    reference = grads_of(torch.baddbmm(b, x, w), (leaf, w, b))
    got = grads_of(BATCHED["onednn"](b, x, w), (leaf, w, b))
    torch.testing.assert_close(got, reference, **FP32_TOL)


@pytest.mark.parametrize("path", ["onednn", "mkl"])
@pytest.mark.parametrize("preset", PRESETS)
def test_the_update_on_either_path_equals_the_autograd_implementation(preset, path, monkeypatch):
    monkeypatch.setattr(matmul_path, "measure_paths", forced(path))
    gradients = preset != "crossq"  # CrossQ's policy has no gradient before its delayed first step
    ours, history = updated_agent(
        small_config(preset, kernels="fastest-matmul"), UPDATES, gradients=gradients
    )
    _, reference = updated_agent(
        small_config(preset, kernels="autograd"), UPDATES, gradients=gradients
    )
    products = ours.critic_ensemble.products
    first_linear = next(m for m in ours.policy.trunk if hasattr(type(m), "products"))
    assert isinstance(products, FastestProducts) and first_linear.products is products
    assert ours.target_ensemble is None or ours.target_ensemble.products is products
    counts = products.counts()
    assert counts[path] > 0 and counts[{"mkl": "onednn", "onednn": "mkl"}[path]] == 0
    if path == "mkl":
        assert_same_history(history, reference)  # bit for bit: the reference's own ops
    else:
        assert_same_history(history, reference, **FP32_TOL)


def test_the_reference_networks_keep_torchs_own_products():
    agent, _ = updated_agent(small_config("sac", kernels="autograd"), 1)
    hooks = [
        m
        for net in (agent.policy, agent.critic_ensemble, agent.target_ensemble)
        for m in net.modules()
        if hasattr(type(m), "products")
    ]
    assert len(hooks) >= 5 and all(m.products is TORCH_PRODUCTS for m in hooks)


def test_the_faster_path_wins_ties_stay_on_mkl_and_each_shape_is_measured_once(own_cache):
    assert choose({"mkl": 1.0, "onednn": 0.5}) == "onednn"
    assert choose({"mkl": 1.0, "onednn": 0.97}) == "mkl"  # within the tie margin
    assert choose({"mkl": 0.5, "onednn": 1.0}) == "mkl"
    measured = []

    def measure(shape):
        measured.append(shape)
        return {"mkl": 2.0, "onednn": 1.0} if shape.fan_out == 8 else {"mkl": 1.0, "onednn": 2.0}

    products = FastestProducts(own_cache, "a cpu", measure)
    x, w8, w4 = torch.randn(5, 3), torch.randn(8, 3), torch.randn(4, 3)
    for _ in range(3):
        torch.testing.assert_close(products.linear(x, w8), F.linear(x, w8))
        assert torch.equal(products.linear(x, w4), F.linear(x, w4))
    assert [s.fan_out for s in measured] == [8, 4]
    assert products.counts() == {"mkl": 1, "onednn": 1}
    with torch.no_grad():
        products.linear(x, w8.requires_grad_())  # no gradient under no_grad: the same shape
    assert len(measured) == 2
    products.linear(x, w8)  # with a weight gradient: another shape
    assert len(measured) == 3 and measured[-1].weight_grad and not measured[-1].input_grad
    assert all(f"{torch.get_num_threads()} thread(s)" in key for key in products.choices)


def test_the_choices_are_cached_per_cpu_kind_and_torch_version(own_cache):
    choices = {"linear 1x5: 3->8, grads of none, 1 thread(s)": {"path": "onednn", "seconds": {}}}
    write_choices(own_cache, "cpu A", choices)
    assert read_choices(own_cache, "cpu A") == choices
    assert read_choices(own_cache, "cpu B") == {}  # another CPU kind measures afresh
    data = json.loads(own_cache.read_text())
    assert data["torch"] == torch.__version__
    own_cache.write_text(json.dumps({**data, "torch": "0.0.1"}))
    assert read_choices(own_cache, "cpu A") == {}
    own_cache.write_text("{ damaged")
    assert read_choices(own_cache, "cpu A") == {}
    write_choices(own_cache, "cpu A", {**choices, "bad": {"path": "gpu"}})
    assert read_choices(own_cache, "cpu A") == choices  # a damaged entry is left out
    link = own_cache.with_name("link.json")
    link.symlink_to(own_cache)
    assert read_choices(link, "cpu A") == {}

    def must_not_measure(shape):
        raise AssertionError(f"measured {shape} again")

    cached = FastestProducts(own_cache, "cpu A", must_not_measure)
    with torch.no_grad():
        y = cached.linear(torch.randn(5, 3), torch.randn(8, 3))
    assert y.shape == (5, 8)


def test_a_run_caches_its_choices_under_this_cpu_kind(own_cache, monkeypatch):
    monkeypatch.setattr(matmul_path, "measure_paths", forced("onednn"))
    updated_agent(small_config("sac", kernels="fastest-matmul"), 1)
    data = json.loads(own_cache.read_text())
    assert data["cpu"] == cpu_kind()["label"] and data["choices"]
    assert {entry["path"] for entry in data["choices"].values()} == {"onednn"}


def test_the_measurement_times_both_paths_and_leaves_the_random_stream_alone():
    state = torch.get_rng_state()
    for weight_grad, input_grad in GRADS:
        seconds = measure_paths(Shape("batched", 2, 8, 5, 7, weight_grad, input_grad))
        assert set(seconds) == {"mkl", "onednn"} and all(t > 0 for t in seconds.values())
    assert torch.equal(torch.get_rng_state(), state)


def test_the_name_is_refused_where_it_cannot_run_and_kept_by_a_plain_resume(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match="--kernels fastest-matmul cannot run this configuration"):
        small_config("sac", kernels="fastest-matmul", precision="bf16")
    assert resolve_kernels(small_config("sac"), recorded="fastest-matmul").ran == "fastest-matmul"
    monkeypatch.setattr(matmul_path, "measure_paths", forced("onednn"))
    run_flags = [
        "Pendulum-v1",
        "--steps",
        "230",
        "--start-steps",
        "200",
        "--batch-size",
        "32",
        "--hidden",
        "16,16",
        "--eval-every",
        "0",
        "--save-every",
        "0",
        "--threads",
        "1",
        "--quiet",
        "--runs-dir",
        tmp_path / "runs",
        "--algo",
        "sac",
    ]
    redq("train", *run_flags, "--kernels", "fastest-matmul", check=True)
    run = only_run(tmp_path / "runs")
    config = json.loads((run / "config.json").read_text())
    config["kernels"] = "auto"  # what config.json says no longer decides: status.json's record does
    (run / "config.json").write_text(json.dumps(config))
    redq("resume", run, "--steps", "240", "--quiet", check=True)
    status = json.loads((run / "status.json").read_text())
    assert status["step"] == 240 and status["agent"]["kernels"]["ran"] == "fastest-matmul"
    assert status["agent"]["update_path"].startswith("fastest-matmul")
