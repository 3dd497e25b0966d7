"""CrossQ: the joint pass, no target networks, policy delay, modes, config and ids, a learning
check."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch
from conftest import TINY, only_run, read_rows, redq

from redq_cli.algo.agent import Agent
from redq_cli.algo.batch_renorm import renorm_layers
from redq_cli.algo.buffer import Batch
from redq_cli.algo.config import ConfigError, RunConfig, experiment_id, resolve_config
from redq_cli.algo.make_agent import AUTOGRAD, make_agent
from redq_cli.algo.nets import CriticEnsemble
from redq_cli.algo.updates import crossq
from redq_cli.algo.updates.parts import sample_next_actions, training_mode
from redq_cli.runs.config_format import config_from_record

OBS, ACT, B = 5, 2, 16


def make_crossq(**kw) -> Agent:
    torch.manual_seed(0)
    cfg = resolve_config(
        "crossq", policy_hidden=(16, 16), critic_hidden=(32, 32), start_steps=256, **kw
    )
    return make_agent(cfg, OBS, ACT, torch.device("cpu"))


def make_batch(seed=1) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(B, OBS, generator=g),
        act=torch.rand(B, ACT, generator=g) * 2 - 1,
        rew=torch.randn(B, generator=g),
        next_obs=torch.randn(B, OBS, generator=g) + 1.0,
        terminated=(torch.rand(B, generator=g) < 0.2).float(),
    )


def renorm_state(module) -> list[torch.Tensor]:
    return [
        t.clone()
        for layer in renorm_layers(module)
        for t in (layer.running_mean, layer.running_var, layer.calls)
    ]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b))


# ---------------------------------------------------------------------------- preset, ids, config


def test_preset_follows_the_paper_and_the_authors_code():
    cfg = resolve_config("crossq")
    assert (cfg.n_critics, cfg.m_subset, cfg.utd, cfg.policy_delay) == (2, 2, 1, 3)
    assert (
        cfg.lr == 1e-3
        and cfg.adam_betas == (0.5, 0.999)
        and cfg.batch_renorm
        and cfg.renorm_warmup == 100_000
    )
    assert cfg.policy_hidden == (256, 256) and cfg.critic_hidden == (
        1024,
        1024,
    )  # the paper: 2048 (see docs)
    agent = make_agent(
        resolve_config("crossq", critic_hidden=(32, 32)), OBS, ACT, torch.device("cpu")
    )
    assert agent.algorithm is crossq and agent.target_ensemble is None
    assert "target_ensemble" not in agent.state_dict()
    assert agent.policy_optimizer.param_groups[0]["betas"] == (0.5, 0.999)
    assert agent.critic_optimizer.param_groups[0]["betas"] == (0.5, 0.999)
    assert agent.alpha_optimizer.param_groups[0]["betas"] == (0.9, 0.999)  # as in the authors' code
    assert all(
        g["lr"] == 1e-3
        for o in (agent.policy_optimizer, agent.critic_optimizer, agent.alpha_optimizer)
        for g in o.param_groups
    )
    assert agent.update_path.startswith("autograd") and agent.kernel_choice.ran == "autograd"
    assert "batch renormalization" in agent.kernel_choice.why and agent.implementation is AUTOGRAD
    # input plus two hidden layers, in both networks
    assert len(renorm_layers(agent.critic_ensemble)) == len(renorm_layers(agent.policy)) == 3


@pytest.mark.parametrize(
    "kw, expected",
    [
        ({}, "CROSSQ_alphaauto"),
        ({"critic_hidden": (2048, 2048)}, "CROSSQ_alphaauto_critic2048x2048"),
        ({"critic_hidden": (1024, 1024)}, "CROSSQ_alphaauto"),
        ({"hidden": (64, 64)}, "CROSSQ_alphaauto_critic64x64_policy64x64"),
        (
            {"alpha": 0.1, "lr": 3e-4, "policy_delay": 1, "renorm_warmup": 0},
            "CROSSQ_alpha0.1_lr0.0003_delay1_warmup0",
        ),
        ({"n_critics": 3, "m_subset": 3}, "CROSSQ_alphaauto_N3_G1_M3"),
    ],
)
def test_experiment_ids_name_every_setting_that_differs_from_the_preset(kw, expected):
    assert experiment_id(resolve_config("crossq", **kw)) == expected


def test_ids_of_the_other_algorithms_ignore_widths_as_before():
    assert experiment_id(resolve_config("sac", alpha=0.2, hidden=(64, 64))) == "SAC_alpha0.2"
    assert (
        experiment_id(
            resolve_config("redq", alpha=0.05, n_critics=5, utd=5, critic_hidden=(512, 512))
        )
        == "REDQ_alpha0.05_N5_G5_M2"
    )


@pytest.mark.parametrize(
    "algo, kw, fragment",
    [
        ("sac", {"policy_delay": 2}, "--policy-delay applies to --algo crossq only"),
        ("crossq", {"m_subset": 1}, "must equal -N"),
        ("crossq", {"renorm_warmup": -1}, "--renorm-warmup"),
        ("crossq", {"critic_hidden": (0,)}, "--critic-hidden"),
        ("redq", {"batch_renorm": True}, "crossq only"),
    ],
)
def test_crossq_validation(algo, kw, fragment):
    with pytest.raises(ConfigError, match=fragment):
        resolve_config(algo, **kw)


def test_widths_are_separate_and_round_trip_through_config_json():
    cfg = resolve_config("redq", hidden=(64, 64), critic_hidden=(128, 128))
    assert cfg.policy_hidden == (64, 64) and cfg.critic_hidden == (128, 128)
    data = cfg.to_json()
    assert (
        data["policy_hidden"] == [64, 64]
        and data["critic_hidden"] == [128, 128]
        and "hidden" not in data
    )
    assert RunConfig.from_json(json.loads(json.dumps(data))) == cfg


def test_old_config_json_with_one_hidden_list_migrates():
    old = {
        k: v
        for k, v in resolve_config("sac").to_json().items()
        if k
        not in (
            "policy_hidden",
            "critic_hidden",
            "adam_betas",
            "policy_delay",
            "batch_renorm",
            "renorm_warmup",
        )
    }
    old["hidden"] = [64, 32]
    cfg = config_from_record(old)
    assert cfg.policy_hidden == cfg.critic_hidden == (64, 32) and cfg.adam_betas == (0.9, 0.999)
    assert cfg.experiment_id == "SAC_alphaauto"


# ---------------------------------------------------------------------------- the joint pass


def test_joint_pass_equals_two_passes_in_eval_mode_only():
    torch.manual_seed(0)
    from redq_cli.algo.batch_renorm import RenormSettings

    ens = CriticEnsemble(2, OBS, ACT, (16, 16), renorm=RenormSettings(warmup=0))
    batch, next_act = make_batch(), torch.rand(B, ACT) * 2 - 1
    with training_mode(ens):  # give the running statistics something to hold
        for seed in range(3):
            other = make_batch(seed + 5)
            ens(other.obs, other.act)
    ens.eval()
    joint = ens(torch.cat([batch.obs, batch.next_obs]), torch.cat([batch.act, next_act]))
    separate = torch.cat([ens(batch.obs, batch.act), ens(batch.next_obs, next_act)], dim=1)
    torch.testing.assert_close(joint, separate)
    before = renorm_state(ens)
    with training_mode(ens):
        joint = ens(torch.cat([batch.obs, batch.next_obs]), torch.cat([batch.act, next_act]))
        joint_stats = renorm_state(ens)
        for layer, saved in zip(renorm_layers(ens), before[0::3]):
            layer.running_mean.copy_(saved)
        separate = torch.cat([ens(batch.obs, batch.act), ens(batch.next_obs, next_act)], dim=1)
    # in training mode each half is normalised with the statistics of the batch it is in: they
    # differ
    assert not torch.allclose(joint, separate, atol=1e-3)
    # and the joint pass's statistics are those of the concatenated batch
    # (first layer: the raw inputs)
    x = torch.cat(
        [torch.cat([batch.obs, batch.next_obs]), torch.cat([batch.act, next_act])], dim=-1
    )
    torch.testing.assert_close(joint_stats[0], 0.99 * before[0] + 0.01 * x.mean(0).expand(2, 1, -1))


def test_a_dead_relu_unit_gives_finite_gradients():
    """A unit dead for the whole batch has batch variance 0, where sqrt's gradient is infinite: the
    ReLU's backward must mask the NaN it makes, in the warm-up (r = 1, d = 0) and after it."""
    from redq_cli.algo.batch_renorm import RenormSettings

    for warmup in (10, 0):
        torch.manual_seed(0)
        ens = CriticEnsemble(2, OBS, ACT, (16, 16), renorm=RenormSettings(warmup=warmup))
        with torch.no_grad():
            ens.weights[0][:, :, 3] = (
                0.0  # unit 3 of the first hidden layer: always -1 before its ReLU
            )
            ens.biases[0][:, :, 3] = -1.0
        batch = make_batch()
        with training_mode(ens):
            q = ens(torch.cat([batch.obs, batch.next_obs]), torch.cat([batch.act, batch.act]))
        q.sum().backward()
        assert all(torch.isfinite(p.grad).all() for p in ens.parameters() if p.grad is not None), (
            warmup
        )


def test_critic_target_bootstraps_from_the_online_critics_min_without_targets():
    agent = make_crossq()
    with torch.no_grad():  # critic i outputs c_i for every input: zero last weights, constant bias
        agent.critic_ensemble.weights[-1].zero_()
        agent.critic_ensemble.biases[-1].copy_(torch.tensor([1.0, 3.0]).view(2, 1, 1))
    batch = make_batch()
    next_actions = sample_next_actions(agent, [batch], agent.parts.distribution)[0]
    with training_mode(agent.critic_ensemble):
        loss, _ = crossq.critic_loss(agent, batch, next_actions)
    y = batch.rew + 0.99 * (1 - batch.terminated) * (1.0 - agent.alpha * next_actions.log_prob)
    expected = ((1.0 - y) ** 2).mean() + ((3.0 - y) ** 2).mean()
    torch.testing.assert_close(loss, expected)


def test_policy_loss_takes_the_min_over_critics_in_eval_mode():
    agent = make_crossq()
    with torch.no_grad():
        agent.critic_ensemble.weights[-1].zero_()
        agent.critic_ensemble.biases[-1].copy_(torch.tensor([2.0, 5.0]).view(2, 1, 1))
    obs = make_batch().obs
    critics_before, policy_before = renorm_state(agent.critic_ensemble), renorm_state(agent.policy)
    torch.manual_seed(3)
    with training_mode(agent.policy):
        loss, log_prob = crossq.policy_loss(agent, obs)
    torch.testing.assert_close(loss, (agent.alpha * log_prob - 2.0).mean())
    assert same(
        critics_before, renorm_state(agent.critic_ensemble)
    )  # critics: running statistics only
    assert not same(policy_before, renorm_state(agent.policy))  # policy: training mode


def test_next_actions_and_acting_use_the_policy_in_eval_mode():
    agent = make_crossq()
    before = renorm_state(agent.policy)
    sample_next_actions(agent, [make_batch()], agent.parts.distribution)
    agent.act(np.zeros(OBS, dtype=np.float32))
    assert same(before, renorm_state(agent.policy)) and not agent.policy.training


def test_policy_and_alpha_step_once_per_three_critic_steps():
    agent = make_crossq()
    policy_changes, alpha_changes, critic_changes = [], [], []
    for step in range(1, 10):
        policy = [p.clone() for p in agent.policy.parameters()]
        critic = [p.clone() for p in agent.critic_ensemble.parameters()]
        alpha = agent.log_alpha.detach().clone()
        agent.update([make_batch(step)])
        policy_changes.append(not same(policy, list(agent.policy.parameters())))
        critic_changes.append(not same(critic, list(agent.critic_ensemble.parameters())))
        alpha_changes.append(not torch.equal(alpha, agent.log_alpha.detach()))
    assert policy_changes == alpha_changes == [False, False, True] * 3
    assert all(critic_changes)
    assert agent.summary()["critic_steps"] == 9 and agent.summary()["policy_steps"] == 3


def test_delay_counts_critic_steps_across_environment_steps_and_checkpoints():
    """With G = 2 the policy steps after critic steps 3 and 6: inside the 2nd and 3rd env steps."""
    agent = make_crossq(utd=2)
    agent.update([make_batch(1), make_batch(2)])
    restored = make_crossq(utd=2)
    saved = io.BytesIO()
    torch.save(agent.state_dict(), saved)
    restored.load_state_dict(torch.load(io.BytesIO(saved.getvalue()), weights_only=True))
    assert restored.critic_steps == 2
    for one in (agent, restored):
        torch.manual_seed(7)
        one.update([make_batch(3), make_batch(4)])
    for a, b in zip(agent.policy.state_dict().values(), restored.policy.state_dict().values()):
        assert torch.equal(a, b)
    assert restored.summary()["policy_steps"] == 1


def test_alpha_loss_is_the_authors_alpha_times_entropy_gap():
    agent = make_crossq()
    log_prob = torch.tensor([-1.0, 0.5, 2.0])
    agent.log_alpha.data.fill_(np.log(0.3))
    loss = crossq.alpha_loss(agent, log_prob)
    torch.testing.assert_close(loss, torch.tensor(0.3 * (-log_prob.mean().item() + ACT)))
    loss.backward()  # d/d log alpha = alpha (entropy - target)
    torch.testing.assert_close(
        agent.log_alpha.grad, torch.tensor(0.3 * (-log_prob.mean().item() + ACT))
    )


# ---------------------------------------------------------------------------- end to end


def test_train_records_widths_phase_and_path_and_eval_loads_it(tmp_path):
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "crossq",
        "--steps",
        "400",
        "--critic-hidden",
        "48,48",
        "--renorm-warmup",
        "100",
        "--eval-every",
        "400",
        "--eval-episodes",
        "1",
        "--save-every",
        "0",
        "--runs-dir",
        tmp_path,
        *TINY,
        check=True,
    )
    run = only_run(tmp_path)
    assert run.name == "CROSSQ_alphaauto_critic48x48_policy32x32_warmup100-Pendulum-s0"
    cfg = json.loads((run / "config.json").read_text())
    assert (
        cfg["critic_hidden"] == [48, 48]
        and cfg["policy_hidden"] == [32, 32]
        and cfg["policy_delay"] == 3
    )
    status = json.loads((run / "status.json").read_text())
    # 400 - 256 + 1 = 145 critic steps, 48 policy steps (every third)
    assert status["agent"]["batch_renorm"]["critics"] == {
        "calls": 145,
        "warmup": 100,
        "phase": "renorm",
    }
    assert status["agent"]["batch_renorm"]["policy"]["calls"] == 48
    assert status["agent"]["batch_renorm"]["policy"]["phase"].startswith("warm-up")
    assert status["agent"]["update_path"].startswith("autograd")
    assert (
        status["agent"]["kernels"]["ran"] == "autograd"
        and "batch renormalization" in status["agent"]["kernels"]["why"]
    )
    # redq eval rebuilds the batch-renorm policy, in eval mode: it reproduces the training
    # evaluation exactly
    proc = redq("eval", run, "--episodes", "1", "--json", check=True)
    assert json.loads(proc.stdout)["mean_return"] == float(
        read_rows(run / "evals.csv")[-1]["mean_return"]
    )


def test_bench_takes_algo_and_critic_width():
    proc = redq(
        "bench",
        "Pendulum-v1",
        "--algo",
        "crossq",
        "--critic-hidden",
        "64,64",
        "--steps",
        "3",
        "--warmup",
        "1",
        "--threads",
        "1",
        "--no-rss-1m",
        "--json",
        check=True,
    )
    result = json.loads(proc.stdout)
    assert result["settings"]["algo"] == "crossq" and result["settings"]["critic_hidden"] == [
        64,
        64,
    ]
    assert result["settings"]["policy_hidden"] == [256, 256] and result["env_steps_per_s"] > 0


@pytest.mark.slow
def test_crossq_learns_pendulum(tmp_path):
    """The learning check, as SAC's: CrossQ on Pendulum-v1 from about -1400 to above -400 within 5k
    steps."""
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "crossq",
        "--steps",
        "5000",
        "--start-steps",
        "1000",
        "--critic-hidden",
        "256,256",
        "--policy-hidden",
        "64,64",
        "--renorm-warmup",
        "2000",
        "--eval-every",
        "1000",
        "--eval-episodes",
        "3",
        "--threads",
        "1",
        "--quiet",
        "--runs-dir",
        tmp_path,
        check=True,
    )
    evals = read_rows(only_run(tmp_path) / "evals.csv")
    returns = np.array([float(r["mean_return"]) for r in evals])
    assert returns[0] < -900
    assert returns[-1] > -400
