"""Every speed path of the update against the plain computation.

Tolerances (all on CPU):
- fp32 batched ensemble + fused Adam + foreach polyak, on either
  implementation (--kernels fused and autograd), vs the plain per-critic
  reference (testkit/reference_redq.py), whole updates: 1e-5 absolute on
  weights (the two Adams order their float operations differently);
- torch.compile vs eager, whole updates: 1e-4 relative / 1e-5 absolute on losses, weights and Adam
  state;
- bf16 autocast vs fp32 forward: 3e-2 of the output scale (bf16 keeps 8 bits
  of mantissa); gradients: cosine similarity above 0.99;
- repeats: bit-identical (fp32 and bf16);
- the hand-written ensemble backward (algo/kernels/ensemble_mlp.py) vs plain autograd ops:
  Q values 1e-5 relative / 1e-6 absolute, input gradients the same (weight
  gradients are covered by test_maths' ensemble-vs-separate-MLPs test);
- sign-bit ReLU and its mask vs torch.relu / torch.where: bit-identical;
- the autograd-free policy trunk vs the nn.Module path: bit-identical in
  fp32, 2e-2 in bf16;
- the policy objective's gradient written out (algo/kernels/policy_gradient.py) vs
  autograd of the policy loss (updates/redq.py's policy_loss): 1e-6 (loss, log pi, every gradient).
Whole updates of two implementations against each other: test_kernels.py (fused) and
test_compiled_update.py (compiled), through helpers.updated_agent and assert_same_history.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import ROOT, redq
from helpers import (
    ACT,
    OBS,
    assert_same_history,
    filled_buffer,
    separate_critics,
    small_config,
    updated_agent,
)

from redq_cli.algo.agent import Agent
from redq_cli.algo.config import resolve_config
from redq_cli.algo.kernels.ensemble_mlp import relu_by_sign_bit_, relu_mask_backward
from redq_cli.algo.kernels.fused_nets import FusedReluEnsemble, distribution_without_autograd
from redq_cli.algo.kernels.policy_gradient import policy_loss_with_gradient
from redq_cli.algo.kernels.speed import compiler_missing_reason, keep_freed_memory
from redq_cli.algo.make_agent import make_agent
from redq_cli.algo.nets import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    CriticEnsemble,
    TanhGaussianPolicy,
    squashed_gaussian_log_prob,
)
from redq_cli.algo.updates import redq as redq_update
from redq_cli.train.bench import flops_per_update
from testkit.reference_redq import ReferenceREDQ


def small_cfg(**kw):
    return small_config("redq", **kw)


def all_params(agent: Agent) -> list[torch.Tensor]:
    return [
        *agent.policy.parameters(),
        *agent.critic_ensemble.parameters(),
        *agent.target_ensemble.parameters(),
        agent.log_alpha,
    ]


def max_diff(a: list[torch.Tensor], b: list[torch.Tensor]) -> float:
    return max(float((x.detach() - y.detach()).abs().max()) for x, y in zip(a, b))


# ---------------------------------------------------------------- fp32: ours vs the plain reference


def copy_into_reference(agent: Agent, ref: ReferenceREDQ) -> None:
    with torch.no_grad():
        ref.policy.load_state_dict(
            {
                "trunk.0.weight": agent.policy.trunk[0].weight,
                "trunk.0.bias": agent.policy.trunk[0].bias,
                "trunk.2.weight": agent.policy.trunk[2].weight,
                "trunk.2.bias": agent.policy.trunk[2].bias,
                "mean_head.weight": agent.policy.mean.weight,
                "mean_head.bias": agent.policy.mean.bias,
                "log_std_head.weight": agent.policy.log_std.weight,
                "log_std_head.bias": agent.policy.log_std.bias,
            }
        )
        for ens, plain in (
            (agent.critic_ensemble, ref.critics),
            (agent.target_ensemble, ref.targets),
        ):
            for i, critic in enumerate(plain):
                linears = [m for m in critic if isinstance(m, torch.nn.Linear)]
                for layer, lin in enumerate(linears):
                    lin.weight.copy_(ens.weights[layer][i].T)
                    lin.bias.copy_(ens.biases[layer][i, 0])


@pytest.mark.parametrize("kernels", ["fused", "autograd"])
def test_fp32_update_matches_the_plain_per_critic_reference(kernels, monkeypatch):
    """Batched ensemble, one fused Adam, foreach polyak, detached critics in the policy step == the
    plain code."""
    cfg = small_cfg(
        m_subset=3, kernels=kernels
    )  # M = N: the target subset is all critics: no subset draws
    torch.manual_seed(0)
    agent = make_agent(cfg, OBS, ACT, torch.device("cpu"))
    assert agent.kernel_choice.ran == kernels
    ref = ReferenceREDQ(
        OBS, ACT, cfg.n_critics, cfg.m_subset, cfg.critic_hidden, cfg.lr, cfg.gamma, cfg.tau, None
    )
    copy_into_reference(agent, ref)
    # The subset draws (line 7) consume no torch RNG, like the reference's (numpy) ones: all
    # critics.
    monkeypatch.setattr(torch, "randperm", lambda n, device=None: torch.arange(n, device=device))
    buf, rng = filled_buffer(), np.random.default_rng(1)
    for _ in range(3):
        batches = buf.sample(rng, cfg.utd, cfg.batch_size, torch.device("cpu"))
        torch.manual_seed(7)
        agent.update(batches)
        torch.manual_seed(7)
        ref.update(batches)
    for ens, plain in ((agent.critic_ensemble, ref.critics), (agent.target_ensemble, ref.targets)):
        for i, critic in enumerate(plain):
            linears = [m for m in critic if isinstance(m, torch.nn.Linear)]
            for layer, lin in enumerate(linears):
                assert (
                    max_diff(
                        [ens.weights[layer][i].T, ens.biases[layer][i, 0]], [lin.weight, lin.bias]
                    )
                    < 1e-5
                )
    assert (
        max_diff(list(agent.policy.parameters()), [p for name, p in ref.policy.named_parameters()])
        < 1e-5
    )
    assert abs(float(agent.alpha) - ref.alpha) < 1e-6
    assert float(agent.alpha) != 1.0  # alpha really was updated (3 steps)


def test_speed_levers_are_active():
    agent, _ = updated_agent(small_cfg(), 0)
    major, minor = (int(x) for x in torch.__version__.split(".")[:2])
    if (major, minor) >= (2, 4):  # fused Adam on CPU
        assert all(
            opt.param_groups[0]["fused"] for opt in (agent.critic_optimizer, agent.policy_optimizer)
        )
    assert (
        len(agent.critic_optimizer.param_groups[0]["params"]) == 6
    )  # stacked: 3 weights + 3 biases for all N
    if sys.platform.startswith("linux"):
        assert keep_freed_memory() is True


def policy_loss_in_float64(policy, critic_ensemble, obs, alpha, noise):
    """The policy objective built from plain modules in float64, differentiated by autograd:
    (loss, grads)."""
    policy = copy.deepcopy(policy).double()
    critics = [critic.double() for critic in separate_critics(critic_ensemble)]
    obs = obs.double()
    h = policy.trunk(obs)
    mean, log_std = policy.mean(h), policy.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)
    pre_tanh = mean + log_std.exp() * noise.double()
    action = torch.tanh(pre_tanh)
    log_prob = squashed_gaussian_log_prob(mean, log_std, pre_tanh)
    q_mean = torch.stack(
        [critic(torch.cat([obs, action], dim=-1)).squeeze(-1) for critic in critics]
    ).mean(dim=0)
    loss = (float(alpha) * log_prob - q_mean).mean()
    loss.backward()
    return loss.detach(), [p.grad for p in policy.parameters()]


@pytest.mark.parametrize("alpha", [None, 0.2])  # learned (starts at 1.0) and fixed
@pytest.mark.parametrize("clamped", [False, True])
def test_policy_gradient_by_hand_equals_the_float64_gradient(alpha, clamped):
    cfg = small_cfg(alpha=alpha)
    agent, _ = updated_agent(cfg, 1)
    obs = torch.randn(cfg.batch_size, OBS)
    if clamped:  # push one log-std above its clamp for some states and the other below it for all
        with torch.no_grad():
            agent.policy.log_std.weight[0].mul_(400.0)
            agent.policy.log_std.bias[1].fill_(-25.0)
        raw_log_std = agent.policy.log_std(agent.policy.trunk(obs))
        assert (raw_log_std[:, 0] > LOG_STD_MAX).any() and (raw_log_std[:, 0] < LOG_STD_MAX).any()
        assert (raw_log_std[:, 1] < LOG_STD_MIN).all()
    torch.manual_seed(7)
    noise = torch.randn(cfg.batch_size, ACT)  # what the hand-written path draws after the same seed
    expected_loss, expected_grads = policy_loss_in_float64(
        agent.policy, agent.critic_ensemble, obs, agent.alpha, noise
    )

    torch.manual_seed(7)
    autograd_loss, autograd_log_prob = redq_update.policy_loss(
        agent, obs
    )  # the same float32 formulas, for the values
    critic_grads = [p.grad.clone() for p in agent.critic_ensemble.parameters()]
    torch.manual_seed(7)
    loss, log_prob = policy_loss_with_gradient(
        agent.policy, agent.critic_ensemble, obs, agent.alpha
    )

    torch.testing.assert_close(loss, autograd_loss.detach(), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(log_prob, autograd_log_prob, rtol=1e-6, atol=1e-6)
    if (
        not clamped
    ):  # (at log std -20, float32 log pi itself loses digits: u - mu is below mu's resolution)
        torch.testing.assert_close(loss.double(), expected_loss, rtol=1e-5, atol=1e-5)
    for (name, p), grad in zip(agent.policy.named_parameters(), expected_grads):
        assert grad.abs().max() > 0 or (clamped and name == "log_std.bias"), name
        torch.testing.assert_close(p.grad.double(), grad, rtol=1e-4, atol=1e-6, msg=name)
    if clamped:
        assert (
            agent.policy.log_std.bias.grad[1] == 0.0
        )  # below the clamp for every state: no gradient
    assert all(
        torch.equal(p.grad, g) for p, g in zip(agent.critic_ensemble.parameters(), critic_grads)
    )


def test_detached_parameters_keep_values_and_input_gradients():
    torch.manual_seed(0)
    ens = CriticEnsemble(3, OBS, ACT, (16, 16), dropout=0.0, layer_norm=True)
    obs = torch.randn(8, OBS)
    act = torch.randn(8, ACT, requires_grad=True)
    q1 = ens(obs, act)
    (g1,) = torch.autograd.grad(q1.sum(), act)
    q2 = ens(obs, act, detach_params=True)
    (g2,) = torch.autograd.grad(q2.sum(), act, retain_graph=True)
    assert torch.equal(q1, q2) and torch.equal(g1, g2)
    q2.sum().backward()
    assert all(p.grad is None for p in ens.parameters())


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_sign_bit_relu_and_mask_equal_torch_relu_and_its_backward(dtype):
    x = torch.randn(3, 64, 50).to(dtype)
    x[0, 0, :6] = torch.tensor([0.0, -0.0, float("inf"), float("-inf"), 1e-40, -1e-40]).to(dtype)
    expected = torch.relu(x)
    out = relu_by_sign_bit_(x.clone())
    assert torch.equal(out, expected) and not torch.signbit(out).any()  # -0.0 becomes +0.0
    grad = torch.randn(3, 64, 50).to(dtype)
    masked = relu_mask_backward(grad, out)
    assert torch.equal(masked, torch.where(expected > 0, grad, torch.zeros_like(grad)))


def test_fused_ensemble_input_gradients_match_separate_mlps():
    """The policy objective's path: gradients reach the action through the hand-written backward
    only."""
    torch.manual_seed(0)
    ens = FusedReluEnsemble(3, OBS, ACT, (16, 16))
    obs = torch.randn(8, OBS)
    act = torch.randn(8, ACT, requires_grad=True)
    q = ens(obs, act, detach_params=True)
    (grad_fused,) = torch.autograd.grad(q.mean(0).sum(), act)
    act_ref = act.detach().clone().requires_grad_(True)
    x = torch.cat([obs, act_ref], -1)
    q_ref = []
    for k in range(3):  # the k-th critic written out with plain autograd ops
        h = x
        for layer in range(len(ens.weights)):
            h = h @ ens.weights[layer][k].detach() + ens.biases[layer][k, 0].detach()
            h = torch.relu(h) if layer < len(ens.weights) - 1 else h
        q_ref.append(h.squeeze(-1))
    (grad_ref,) = torch.autograd.grad(torch.stack(q_ref).mean(0).sum(), act_ref)
    torch.testing.assert_close(q.detach(), torch.stack(q_ref).detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(grad_fused, grad_ref, rtol=1e-5, atol=1e-6)
    assert all(p.grad is None for p in ens.parameters())


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_policy_trunk_without_autograd_equals_the_module_path(precision):
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(OBS, ACT, (64, 64))
    obs = torch.randn(32, OBS)
    ctx = (
        torch.autocast("cpu", dtype=torch.bfloat16)
        if precision == "bf16"
        else contextlib.nullcontext()
    )
    with ctx:
        with torch.no_grad():
            fast = distribution_without_autograd(policy, obs)
        module = policy.distribution(obs)  # nn.Linear/nn.ReLU under autocast
    for a, b in zip(fast, module):
        if precision == "fp32":
            assert torch.equal(a, b.detach())
        else:
            torch.testing.assert_close(a, b.detach(), rtol=2e-2, atol=2e-2)


@pytest.mark.slow  # builds BipedalWalker's buffer and agent in a child process
def test_phases_script_books_the_operations_of_a_training_step_to_its_phases():
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "bench" / "phases.py"),
            "--algo",
            "sac",
            "--count-ops",
            "--threads",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    total = int(lines[0].split(": ")[1].split()[0])
    by_phase = {line[:26].strip(): int(line[26:]) for line in lines[1:]}
    assert set(by_phase) == {
        "act",
        "env step, store, sample",
        "next actions",
        "target + critic forward",
        "critic backward",
        "adam",
        "polyak",
        "policy + alpha",
    }
    assert all(
        count > 0 for phase, count in by_phase.items() if phase != "env step, store, sample"
    ), by_phase
    assert sum(by_phase.values()) <= total


# ---------------------------------------------------------------- repeat and resume


@pytest.mark.parametrize("precision,algo", [("fp32", "redq"), ("bf16", "redq"), ("bf16", "droq")])
def test_same_results_on_repeat(precision, algo):
    cfg = resolve_config(
        algo, utd=2, hidden=(32, 32), batch_size=64, start_steps=64, precision=precision
    )
    assert_same_history(updated_agent(cfg, 2)[1], updated_agent(cfg, 2)[1])


def test_state_dict_round_trip_continues_bit_identically():
    cfg = small_cfg()
    agent, _ = updated_agent(cfg, 1)
    twin = make_agent(cfg, OBS, ACT, torch.device("cpu"))
    saved = io.BytesIO()
    torch.save(
        agent.state_dict(), saved
    )  # as a checkpoint would (state_dict() holds live optimizer tensors)
    saved.seek(0)
    twin.load_state_dict(torch.load(saved, weights_only=True))
    batches = filled_buffer(seed=3).sample(
        np.random.default_rng(3), cfg.utd, cfg.batch_size, torch.device("cpu")
    )
    state = torch.get_rng_state()
    agent.update(batches)
    torch.set_rng_state(state)
    twin.update(batches)
    assert all(torch.equal(x, y) for x, y in zip(all_params(agent), all_params(twin)))


# ---------------------------------------------------------------- bf16


def cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(F.cosine_similarity(a.flatten(), b.flatten(), dim=0))


def test_bf16_forward_and_gradients_close_to_fp32():
    torch.manual_seed(0)
    ens = CriticEnsemble(4, OBS, ACT, (64, 64))
    policy = TanhGaussianPolicy(OBS, ACT, (64, 64))
    obs, act = torch.randn(128, OBS), torch.rand(128, ACT) * 2 - 1
    q32 = ens(obs, act)
    grads32 = torch.autograd.grad(q32.pow(2).mean(), list(ens.parameters()))
    mean32, log_std32 = policy.distribution(obs)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q16 = ens(obs, act)
        grads16 = torch.autograd.grad(q16.pow(2).mean(), list(ens.parameters()))
        mean16, log_std16 = policy.distribution(obs)
    # Q values and the policy heads stay fp32 numbers; only hidden products ran in bf16.
    assert q16.dtype == mean16.dtype == log_std16.dtype == torch.float32
    q16, q32, mean16, mean32 = (t.detach() for t in (q16, q32, mean16, mean32))
    assert float((q16 - q32).abs().max()) < 3e-2 * float(q32.abs().max())
    assert float((mean16 - mean32).abs().max()) < 3e-2 * float(mean32.abs().max())
    # fp32 master weights receive fp32 gradients pointing the same way.
    assert all(g.dtype == torch.float32 for g in grads16)
    assert min(cosine(a, b) for a, b in zip(grads16, grads32)) > 0.99


def test_bf16_update_keeps_fp32_weights_optimizer_state_and_losses():
    cfg = small_cfg(precision="bf16")
    agent, history = updated_agent(cfg, 2)
    _, history32 = updated_agent(small_cfg(), 2)
    out, out32 = (
        history[-1],
        history32[-1],
    )  # losses, weights and Adam state after the second update
    assert all(p.dtype == torch.float32 for p in all_params(agent))
    for opt in (agent.critic_optimizer, agent.policy_optimizer):
        assert all(
            v.dtype == torch.float32 for s in opt.state.values() for v in s.values() if v.dim() > 0
        )
    assert all(out[k].dtype == torch.float32 for k in ("critic_loss", "mean_q", "policy_loss"))
    # same random stream as fp32, so after two updates the losses are close, not just finite
    assert (
        abs(float(out["critic_loss"]) - float(out32["critic_loss"]))
        < 0.05 * abs(float(out32["critic_loss"])) + 1e-3
    )


# ---------------------------------------------------------------- torch.compile


@pytest.mark.slow  # torch.compile
def test_compiled_update_matches_eager():
    reason = compiler_missing_reason(torch.device("cpu"))
    if reason:
        pytest.skip(reason)
    _, eager = updated_agent(small_cfg(), 2)
    compiled, compiled_history = updated_agent(small_cfg(compile=True), 2)
    assert compiled.kernel_choice.ran == "autograd" and "compile" in compiled.kernel_choice.why
    parts = compiled.parts  # really the compiled path: the two differentiable functions wrapped
    assert parts.critic_step.keywords["critic_loss"] is not redq_update.critic_loss
    assert (
        parts.policy_step.keywords["policy_gradient"].keywords["policy_loss"]
        is not redq_update.policy_loss
    )
    assert_same_history(compiled_history, eager, rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- bench


def test_flops_estimate_matches_the_issue_figure():
    cfg = resolve_config("redq")  # N=10, M=2, G=20, hidden 256x256, batch 256
    per_update = flops_per_update(cfg, 24, 4)  # BipedalWalker
    assert 1.1e9 < per_update < 1.35e9
    tiny = resolve_config("sac", hidden=(2,), batch_size=1, start_steps=1)
    # obs 1, act 1: critic 2*(2*2+2*1)=12, policy 2*(1*2+2*2)=12; critic step 12+2*12+6*12, policy
    # 36+4*12
    assert flops_per_update(tiny, 1, 1) == 12 + 2 * 12 + 6 * 12 + 36 + 4 * 12


@pytest.mark.slow  # measures a 1M-transition buffer in a fresh process
def test_bench_json_end_to_end():
    proc = redq(
        "bench",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "3",
        "--warmup",
        "1",
        "--hidden",
        "16,16",
        "--batch-size",
        "32",
        "--threads",
        "1",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)  # stdout is exactly one JSON document
    for key in ("env_steps_per_s", "updates_per_s", "ms_per_update", "gflops_per_s", "peak_rss_mb"):
        assert result[key] > 0, key
    assert result["updates_per_s"] == pytest.approx(result["env_steps_per_s"])  # G = 1
    assert result["ms_per_update"] == pytest.approx(1000 / result["updates_per_s"])
    s = result["settings"]
    assert (s["algo"], s["n_critics"], s["m_subset"], s["utd"], s["precision"], s["threads"]) == (
        "sac",
        2,
        2,
        1,
        "fp32",
        1,
    )
    # a 1M Pendulum buffer is (3+1+1+3+1) float32 x 1M = 36 MB; its process holds at least that
    assert result["buffer_1m_mb"] == pytest.approx(9 * 4 * 1e6 / 2**20)
    assert result["peak_rss_1m_buffer_mb"] > result["buffer_1m_mb"]


def test_bench_bad_precision_is_one_line_exit_2():
    proc = redq("bench", "Pendulum-v1", "--precision", "fp16", "--no-rss-1m", "--json")
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.strip().count("\n") == 0 and "fp16" in proc.stderr
