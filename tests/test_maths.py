"""The REDQ maths against independent computations, on both implementations of the update
(--kernels)."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from helpers import separate_critics
from torch import nn

from redq_cli.algo.agent import Agent
from redq_cli.algo.buffer import Batch
from redq_cli.algo.config import resolve_config
from redq_cli.algo.kernels.fused_nets import FusedReluEnsemble
from redq_cli.algo.make_agent import make_agent as build_agent
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy, squashed_gaussian_log_prob
from redq_cli.algo.updates import redq
from redq_cli.algo.updates.parts import Parts, sample_next_actions

OBS, ACT, B = 5, 2, 16
KERNELS = {"kernels": "auto"}  # set per test by `implementation`


@pytest.fixture(autouse=True, params=["fused", "autograd"])
def implementation(request, monkeypatch):
    """Every test here runs on both implementations
    (DroQ's critics: autograd only, so `auto` there)."""
    monkeypatch.setitem(KERNELS, "kernels", request.param)


def make_agent(algo="redq", **kw) -> Agent:
    torch.manual_seed(0)
    kernels = KERNELS["kernels"] if algo != "droq" else "auto"
    cfg = resolve_config(algo, hidden=(16, 16), start_steps=256, kernels=kernels, **kw)
    agent = build_agent(cfg, OBS, ACT, torch.device("cpu"))
    assert agent.kernel_choice.ran == ("autograd" if algo == "droq" else kernels)
    return agent


def make_ensemble(n_critics: int, hidden, layer_norm: bool = False) -> CriticEnsemble:
    """A critic ensemble of this test's implementation
    (the fused one runs plain ReLU critics only)."""
    fused = KERNELS["kernels"] == "fused" and not layer_norm
    return (FusedReluEnsemble if fused else CriticEnsemble)(
        n_critics, OBS, ACT, hidden, layer_norm=layer_norm
    )


def update_loss(agent: Agent, batch: Batch, members: torch.Tensor, next_actions) -> torch.Tensor:
    """The critic loss the update computes (lines 8-10) with `members` of the target critics."""
    return redq.critic_loss(agent, batch, next_actions, members)[0]


def loss_to(agent: Agent, batch: Batch, y: torch.Tensor) -> torch.Tensor:
    """sum_i MSE(Q_i(s, a), y): the critic loss for a target y computed here, independently."""
    with torch.no_grad():
        q = agent.critic_ensemble(batch.obs, batch.act)
    return ((q - y) ** 2).mean(dim=1).sum()


def next_actions_of(agent: Agent, batches: list[Batch]):
    return sample_next_actions(agent, batches, agent.parts.distribution)


def spied_parts(agent: Agent, calls: list, critic_step=None) -> Parts:
    """Parts whose steps only record their calls
    (the subset a critic step is given, or "policy")."""

    def record_critic_step(agent, batch, next_action, subset):
        calls.append(subset)
        return torch.tensor(0.0), torch.tensor(0.0)

    return Parts(
        agent.parts.distribution,
        critic_step or record_critic_step,
        lambda agent, obs: calls.append("policy") or torch.tensor(0.0),
    )


def make_batch(seed=1, terminated=None) -> Batch:
    g = torch.Generator().manual_seed(seed)
    term = torch.zeros(B) if terminated is None else terminated
    return Batch(
        obs=torch.randn(B, OBS, generator=g),
        act=torch.rand(B, ACT, generator=g) * 2 - 1,
        rew=torch.randn(B, generator=g),
        next_obs=torch.randn(B, OBS, generator=g),
        terminated=term,
    )


def set_constant_outputs(ensemble: CriticEnsemble, values) -> None:
    """Make critic i output values[i] for every input (zero last layer weights)."""
    with torch.no_grad():
        ensemble.weights[-1].zero_()
        ensemble.biases[-1].copy_(torch.tensor(values, dtype=torch.float32).view(-1, 1, 1))


# ---------------------------------------------------------------------------- ensemble


@pytest.mark.parametrize("layer_norm", [False, True])
def test_batched_ensemble_equals_separate_mlps_forward_and_gradients(layer_norm):
    torch.manual_seed(0)
    ens = make_ensemble(4, (16, 8), layer_norm=layer_norm)
    with torch.no_grad():  # non-trivial LayerNorm affine so its gradient path is exercised
        for p in [*ens.norm_weights, *ens.norm_biases]:
            p.add_(torch.randn_like(p) * 0.1)
    refs = separate_critics(ens)
    batch = make_batch()
    q = ens(batch.obs, batch.act)
    x = torch.cat([batch.obs, batch.act], -1)
    q_ref = torch.stack([r(x).squeeze(-1) for r in refs])
    torch.testing.assert_close(q, q_ref, rtol=1e-5, atol=1e-6)

    target = torch.randn(B)
    ((q - target) ** 2).mean(1).sum().backward()
    for r in refs:
        ((r(x).squeeze(-1) - target) ** 2).mean().backward()
    for layer, w in enumerate(ens.weights):
        lin_index = [i for i, m in enumerate(refs[0]) if isinstance(m, nn.Linear)][layer]
        for i, r in enumerate(refs):
            torch.testing.assert_close(w.grad[i], r[lin_index].weight.grad.T, rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(
                ens.biases[layer].grad[i, 0], r[lin_index].bias.grad, rtol=1e-4, atol=1e-6
            )


def test_members_evaluates_only_the_chosen_critics():
    torch.manual_seed(0)
    ens = make_ensemble(5, (8,))
    batch = make_batch()
    members = torch.tensor([3, 1])
    sub = ens(batch.obs, batch.act, members=members)
    full = ens(batch.obs, batch.act)
    assert sub.shape == (2, B)
    torch.testing.assert_close(sub, full[members])


def test_critics_are_initialised_independently():
    ens = CriticEnsemble(3, OBS, ACT, (8,))
    w = ens.weights[0]
    assert not torch.equal(w[0], w[1]) and not torch.equal(w[1], w[2])
    bound = 1 / math.sqrt(OBS + ACT)
    assert w.abs().max() <= bound  # nn.Linear's default range


# ---------------------------------------------------------------------------- target


def test_target_subset_has_m_distinct_indices_and_covers_all_pairs():
    """Line 7 as the update draws it: each critic step is given a fresh subset."""
    agent = make_agent(n_critics=5, m_subset=2, utd=1)
    seen, subsets = set(), []
    for _ in range(400):
        redq.update(agent, [make_batch()], spied_parts(agent, subsets))
    for idx in (subset.tolist() for subset in subsets if not isinstance(subset, str)):
        assert len(idx) == 2 and len(set(idx)) == 2 and all(0 <= i < 5 for i in idx)
        seen.add(frozenset(idx))
    assert seen == {frozenset(p) for p in itertools.combinations(range(5), 2)}


def test_target_is_min_over_the_drawn_subset_minus_entropy():
    agent = make_agent(n_critics=5, m_subset=3, utd=1, alpha=0.3)
    values = [4.0, -1.0, 2.5, 0.5, 7.0]
    set_constant_outputs(agent.target_ensemble, values)
    term = torch.zeros(B)
    term[:4] = 1.0
    batch = make_batch(terminated=term)
    members = torch.tensor([0, 2, 4])
    (next_actions,) = next_actions_of(agent, [batch])
    log_prob = next_actions.log_prob
    # terminal transitions (the first four) do not bootstrap
    expected = batch.rew + 0.99 * (1 - term) * (min(values[i] for i in (0, 2, 4)) - 0.3 * log_prob)
    torch.testing.assert_close(
        update_loss(agent, batch, members, next_actions), loss_to(agent, batch, expected)
    )


def test_target_with_m_equal_n_is_the_min_over_every_critic_in_any_order():
    """SAC's case: the subset is a permutation of all critics; the target is their plain min."""
    agent = make_agent(n_critics=3, m_subset=3, utd=1, alpha=0.2)
    batch = make_batch()
    (next_actions,) = next_actions_of(agent, [batch])
    with torch.no_grad():
        each = torch.stack(
            [
                c(torch.cat([batch.next_obs, next_actions.action], -1)).squeeze(-1)
                for c in separate_critics(agent.target_ensemble)
            ]
        )
    expected = loss_to(
        agent, batch, batch.rew + 0.99 * (each.min(dim=0).values - 0.2 * next_actions.log_prob)
    )
    for members in ([2, 0, 1], [0, 1, 2], [1, 2, 0], None):  # None: the update's way when M = N
        members = None if members is None else torch.tensor(members)
        torch.testing.assert_close(update_loss(agent, batch, members, next_actions), expected)


def test_next_actions_of_all_minibatches_are_drawn_from_the_policy_at_their_next_obs():
    """One batched policy pass for G minibatches == G separate draws from pi(.|s'_g)."""
    agent = make_agent(n_critics=3, m_subset=2, utd=3)
    batches = [make_batch(s) for s in range(3)]
    drawn = next_actions_of(agent, batches)
    assert len(drawn) == 3
    for batch, next_actions in zip(batches, drawn):
        assert next_actions.action.shape == batch.act.shape
        with torch.no_grad():
            mean, log_std = agent.policy.distribution(batch.next_obs)
        pre_tanh = torch.atanh(next_actions.action.double().clamp(-1 + 1e-12, 1 - 1e-12))
        gaussian = (
            torch.distributions.Normal(mean.double(), log_std.double().exp())
            .log_prob(pre_tanh)
            .sum(-1)
        )
        independent = gaussian - torch.log1p(-(next_actions.action.double() ** 2)).sum(-1)
        torch.testing.assert_close(
            next_actions.log_prob.double(), independent, rtol=1e-3, atol=1e-3
        )
    assert not torch.equal(drawn[0].action, drawn[1].action)  # fresh noise for every minibatch


def test_target_evaluates_only_m_target_critics(monkeypatch):
    agent = make_agent(n_critics=6, m_subset=2, utd=1)
    shapes = []
    original = agent.target_ensemble.forward

    def spy(*args, **kwargs):
        out = original(*args, **kwargs)
        shapes.append(tuple(out.shape))
        return out

    monkeypatch.setattr(agent.target_ensemble, "forward", spy)
    agent.update([make_batch()])
    assert shapes == [(2, B)]


def test_n2_m2_target_equals_sac_clipped_double_q():
    agent = make_agent("sac", alpha=0.2)
    q1, q2 = separate_critics(agent.target_ensemble)
    batch = make_batch()
    (next_actions,) = next_actions_of(agent, [batch])
    a, logp = next_actions.action, next_actions.log_prob
    x = torch.cat([batch.next_obs, a], -1)
    with torch.no_grad():
        sac = batch.rew + 0.99 * (torch.min(q1(x), q2(x)).squeeze(-1) - 0.2 * logp)
    for members in (None, torch.tensor([1, 0])):  # the update passes None when M = N
        torch.testing.assert_close(
            update_loss(agent, batch, members, next_actions),
            loss_to(agent, batch, sac),
            rtol=1e-5,
            atol=1e-5,
        )


def test_critic_loss_is_sum_of_per_critic_mse():
    agent = make_agent(n_critics=3, m_subset=3, utd=1, alpha=0.2)
    batch = make_batch()
    (next_actions,) = next_actions_of(agent, [batch])
    loss = update_loss(agent, batch, None, next_actions)
    with torch.no_grad():
        next_x = torch.cat([batch.next_obs, next_actions.action], -1)
        next_q = torch.stack(
            [c(next_x).squeeze(-1) for c in separate_critics(agent.target_ensemble)]
        )
        y = batch.rew + 0.99 * (next_q.min(dim=0).values - 0.2 * next_actions.log_prob)
    x = torch.cat([batch.obs, batch.act], -1)
    ref = sum(
        nn.functional.mse_loss(c(x).squeeze(-1), y) for c in separate_critics(agent.critic_ensemble)
    )
    torch.testing.assert_close(loss, ref, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------------------- policy


def test_squashed_gaussian_log_prob_matches_change_of_variables():
    torch.manual_seed(0)
    mean = torch.randn(64, 3, dtype=torch.float64)
    log_std = torch.randn(64, 3, dtype=torch.float64) * 0.5
    u = mean + log_std.exp() * torch.randn(64, 3, dtype=torch.float64)
    ours = squashed_gaussian_log_prob(mean, log_std, u)
    # independent reference: Normal density minus log|d tanh(u)/du| = log(1 - tanh(u)^2), computed
    # directly
    normal = torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
    reference = (normal - torch.log1p(-(torch.tanh(u) ** 2))).sum(-1)
    torch.testing.assert_close(ours, reference, rtol=1e-9, atol=1e-9)
    # and numerically: integrate the density of a = tanh(u) over a fine 1-D grid -> 1
    m, s = torch.tensor([[0.3]], dtype=torch.float64), torch.tensor([[-0.4]], dtype=torch.float64)
    a = torch.linspace(-0.999999, 0.999999, 200001, dtype=torch.float64).view(-1, 1)
    density = squashed_gaussian_log_prob(m.expand_as(a), s.expand_as(a), torch.atanh(a)).exp()
    assert abs(torch.trapezoid(density, a.squeeze(-1)).item() - 1.0) < 1e-3


def test_policy_actions_are_bounded_and_log_std_clamped():
    torch.manual_seed(0)
    pi = TanhGaussianPolicy(OBS, ACT, (16,))
    with torch.no_grad():
        pi.log_std.bias.fill_(50.0)
    obs = torch.randn(100, OBS) * 10
    a, _ = pi.sample(obs)
    assert a.abs().max() <= 1.0
    _, log_std = pi.distribution(obs)
    assert log_std.max() <= 2.0


# ---------------------------------------------------------------------------- update steps


def params(module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def unchanged(before, module) -> bool:
    return all(torch.equal(a, b) for a, b in zip(before, module.parameters()))


def test_policy_step_leaves_critics_and_their_grads_alone_and_critic_step_leaves_policy_unchanged():
    agent = make_agent(n_critics=3, m_subset=2, utd=1)
    batch = make_batch()
    critics, policy = params(agent.critic_ensemble), params(agent.policy)
    agent.parts.policy_step(agent, batch.obs)
    assert unchanged(critics, agent.critic_ensemble)
    assert not unchanged(policy, agent.policy)
    assert all(
        p.grad is None or p.grad.abs().sum() == 0 for p in agent.critic_ensemble.parameters()
    )

    critics, policy, targets = (
        params(agent.critic_ensemble),
        params(agent.policy),
        params(agent.target_ensemble),
    )
    agent.parts.critic_step(agent, batch, next_actions_of(agent, [batch])[0], None)
    assert unchanged(policy, agent.policy)
    assert not unchanged(critics, agent.critic_ensemble)
    assert not unchanged(targets, agent.target_ensemble)

    # After a critic step the critics hold gradients: a policy step leaves them, and requires_grad,
    # as they are.
    grads = [p.grad.clone() for p in agent.critic_ensemble.parameters()]
    agent.parts.policy_step(agent, batch.obs)
    assert all(torch.equal(g, p.grad) for g, p in zip(grads, agent.critic_ensemble.parameters()))
    assert all(p.requires_grad for p in agent.critic_ensemble.parameters())


def test_polyak_moves_targets_by_tau():
    """All target critics in one lerp (line 11, redq.polyak) equal the per-parameter rule, to
    1e-6."""
    agent = make_agent(n_critics=3, m_subset=2, utd=1, tau=0.1)
    with torch.no_grad():
        for p in agent.critic_ensemble.parameters():
            p.add_(torch.randn_like(p))
    before_t, online = params(agent.target_ensemble), params(agent.critic_ensemble)
    redq.polyak(agent)
    for t0, o, t1 in zip(before_t, online, agent.target_ensemble.parameters()):
        torch.testing.assert_close(t1, 0.9 * t0 + 0.1 * o, rtol=0, atol=1e-6)


def test_alpha_auto_moves_towards_target_entropy():
    agent = make_agent(n_critics=2, m_subset=2, utd=1)
    assert agent.cfg.alpha_auto and agent.alpha.item() == pytest.approx(1.0)
    batch = make_batch()
    _, log_prob = agent.policy.sample(batch.obs)
    entropy_above_target = (-log_prob.mean()).item() > agent.target_entropy
    agent.parts.policy_step(agent, batch.obs)
    # entropy above the target -> alpha shrinks; below -> it grows
    assert (agent.alpha.item() < 1.0) == entropy_above_target


def test_joint_policy_and_alpha_backward_equals_two_separate_steps():
    """The policy step and alpha's step against the two written out here."""
    agent, reference = (
        make_agent(n_critics=3, m_subset=2, utd=1),
        make_agent(n_critics=3, m_subset=2, utd=1),
    )
    obs = make_batch().obs
    torch.manual_seed(5)
    agent.parts.policy_step(agent, obs)

    torch.manual_seed(5)
    action, log_prob = reference.policy.sample(obs)
    q_mean = reference.critic_ensemble(obs, action, detach_params=True).mean(dim=0)
    policy_loss = (reference.log_alpha.detach().exp() * log_prob - q_mean).mean()
    reference.policy_optimizer.zero_grad()
    policy_loss.backward()
    reference.policy_optimizer.step()
    alpha_loss = -(reference.log_alpha * (log_prob.detach() + reference.target_entropy)).mean()
    reference.alpha_optimizer.zero_grad()
    alpha_loss.backward()
    reference.alpha_optimizer.step()

    assert reference.log_alpha.item() != 0.0  # alpha moved
    torch.testing.assert_close(agent.log_alpha, reference.log_alpha, rtol=0, atol=1e-7)
    for p, q in zip(agent.policy.parameters(), reference.policy.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-7)
    assert all(
        p.grad is None or p.grad.abs().sum() == 0 for p in agent.critic_ensemble.parameters()
    )


def test_fixed_alpha_never_changes():
    agent = make_agent(alpha=0.05, n_critics=2, m_subset=2, utd=1)
    for _ in range(3):
        agent.parts.policy_step(agent, make_batch().obs)
    assert agent.alpha.item() == pytest.approx(0.05)
    assert agent.alpha_optimizer is None


def test_update_runs_g_critic_steps_then_one_policy_step():
    agent = make_agent(n_critics=3, m_subset=2, utd=4)
    calls = []
    redq.update(agent, [make_batch(s) for s in range(4)], spied_parts(agent, calls))
    assert ["policy" if call == "policy" else "critic" for call in calls] == ["critic"] * 4 + [
        "policy"
    ]


def test_droq_preset_has_dropout_and_layer_norm():
    agent = make_agent("droq")
    assert agent.critic_ensemble.dropout == 0.01 and agent.critic_ensemble.layer_norm
    assert agent.target_ensemble.training  # dropout active in the target too (Hiraoka et al.)
    assert (agent.cfg.n_critics, agent.cfg.m_subset, agent.cfg.utd) == (2, 2, 20)
