"""The update's two implementations (`--kernels fused|autograd`) and the one switch between them.

- Every preset the fused implementation supports runs on both from the same
  seed and agrees after every update: losses, every gradient, the weights
  (policy, critics, targets), Adam's state and log alpha, to 1e-5 relative /
  1e-6 absolute in fp32 (the fused ensemble backward and the written-out
  policy gradient round differently from autograd; measured worst difference
  over four updates: 1.2e-7 absolute, 3.4e-7 of a tensor's largest value) and
  to 2e-2 under bf16, where the two cast at different points (measured: 2.0e-3
  absolute). The comparison is helpers.updated_agent / assert_same_history, the
  one every implementation test uses (test_compiled_update.py, test_speed_paths.py).
- Every preset it does not support records autograd and why, and refuses
  `--kernels fused` with one line (exit 2).
- What ran is recorded in status.json and the checkpoints; config.json keeps
  what was asked; a config.json from before the setting loads as `auto`.
"""

from __future__ import annotations

import json

import pytest
import torch
from conftest import only_run, redq
from helpers import ACT, OBS, assert_same_history, small_config, updated_agent

from redq_cli.algo.config import PRESETS, ConfigError
from redq_cli.algo.kernels import IMPLEMENTATIONS, fused_unsupported_reason, resolve_kernels, speed
from redq_cli.algo.kernels.compiled_update import COMPILED
from redq_cli.algo.kernels.fused_nets import FusedReluEnsemble
from redq_cli.algo.kernels.fused_update import FUSED
from redq_cli.algo.kernels.policy_gradient import policy_loss_with_gradient
from redq_cli.algo.kernels.sparse_dropout import SPARSE_DROPOUT
from redq_cli.algo.make_agent import AUTOGRAD, UPDATE_IMPLEMENTATIONS, make_agent
from redq_cli.algo.nets import CriticEnsemble
from redq_cli.algo.updates import redq as redq_update
from redq_cli.runs.config_format import config_from_record
from redq_cli.train.machine import apply_runtime_settings

UPDATES = 4
FP32_TOL, BF16_TOL = dict(rtol=1e-5, atol=1e-6), dict(rtol=2e-2, atol=2e-2)

FUSED_PRESETS = [p for p in PRESETS if fused_unsupported_reason(small_config(p)) is None]
AUTOGRAD_ONLY_PRESETS = [p for p in PRESETS if p not in FUSED_PRESETS]


def test_the_presets_split_as_documented():
    assert FUSED_PRESETS == ["sac", "redq"] and AUTOGRAD_ONLY_PRESETS == ["droq", "crossq"]


@pytest.mark.parametrize("precision,tol", [("fp32", FP32_TOL), ("bf16", BF16_TOL)])
@pytest.mark.parametrize("preset", FUSED_PRESETS)
def test_both_implementations_compute_the_same_update(preset, precision, tol):
    fused, fused_history = updated_agent(
        small_config(preset, precision=precision, kernels="fused"), UPDATES, gradients=True
    )
    plain, plain_history = updated_agent(
        small_config(preset, precision=precision, kernels="autograd"), UPDATES, gradients=True
    )
    assert (fused.kernel_choice.ran, plain.kernel_choice.ran) == ("fused", "autograd")
    assert (
        isinstance(fused.critic_ensemble, FusedReluEnsemble)
        and type(plain.critic_ensemble) is CriticEnsemble
    )
    assert fused.implementation is FUSED and plain.implementation is AUTOGRAD
    assert ("policy step: written-out gradient" in fused.update_path) == (precision == "fp32")
    assert_same_history(fused_history, plain_history, **tol)
    assert (
        not torch.equal(fused.log_alpha, torch.zeros(())) and fused_history[-1]["policy_loss"] != 0
    )  # it learned


@pytest.mark.parametrize("preset", AUTOGRAD_ONLY_PRESETS)
def test_a_preset_the_fused_implementation_does_not_support_runs_and_records_autograd(preset):
    cfg = small_config(preset)
    agent = make_agent(cfg, OBS, ACT, torch.device("cpu"))
    record = agent.summary()["kernels"]
    why = {"droq": "dropout or LayerNorm", "crossq": "batch renormalization"}[preset]
    assert record["asked"] == "auto" and record["ran"] == "autograd" and why in record["why"]
    assert agent.update_path.startswith("autograd") and why in agent.update_path
    assert type(agent.critic_ensemble) is CriticEnsemble and agent.implementation is AUTOGRAD
    with pytest.raises(
        ConfigError, match=f"--kernels fused cannot run this configuration: .*{why}"
    ):
        small_config(preset, kernels="fused")


def test_each_kernels_value_names_its_implementation():
    """The seam: `--kernels` resolves to a name, the name to one Implementation, whose parts the
    algorithm's own update calls (no method replaced on an instance)."""
    assert set(UPDATE_IMPLEMENTATIONS) == set(IMPLEMENTATIONS)
    assert all(impl.name == name for name, impl in UPDATE_IMPLEMENTATIONS.items())
    cases = [
        ("sac", "fused", FUSED),
        ("sac", "autograd", AUTOGRAD),
        ("sac", "auto", FUSED),
        ("sac", "compiled", COMPILED),
        ("droq", "sparse-dropout", SPARSE_DROPOUT),
    ]
    for preset, kernels, expected in cases:
        agent = make_agent(small_config(preset, kernels=kernels), OBS, ACT, torch.device("cpu"))
        assert agent.implementation is expected and agent.kernel_choice.ran == expected.name
        assert type(agent.critic_ensemble) is expected.critic_class
        assert type(agent.target_ensemble) is expected.critic_class
        assert not {"update", "act", "action_distribution", "policy_gradient"} & set(vars(agent))
        assert agent.algorithm is redq_update
        if kernels in ("autograd", "sparse-dropout"):  # the plain update, as the reader reads it
            assert (agent.parts.critic_step, agent.parts.policy_step) == (
                redq_update.critic_step,
                redq_update.policy_step,
            )


def test_compile_runs_on_autograd_and_says_why():
    choice = resolve_kernels(small_config("sac", compile=True))
    assert choice.ran == "autograd" and "--compile" in choice.why
    with pytest.raises(ConfigError, match="--compile"):
        small_config("sac", compile=True, kernels="fused")
    assert resolve_kernels(small_config("sac", kernels="autograd")).record() == {
        "asked": "autograd",
        "ran": "autograd",
        "why": "asked for with --kernels autograd",
    }


def test_the_written_out_policy_gradient_draws_the_noise_policy_sample_draws():
    """One draw function for both: same actions' log pi, and the global random stream left in the
    same state."""
    cfg = small_config("sac")
    agent = make_agent(cfg, OBS, ACT, torch.device("cpu"))
    obs = torch.randn(cfg.batch_size, OBS)
    torch.manual_seed(5)
    _, log_prob = agent.policy.sample(obs)
    after_sample = torch.get_rng_state()
    torch.manual_seed(5)
    _, log_prob_by_hand = policy_loss_with_gradient(
        agent.policy, agent.critic_ensemble, obs, agent.alpha
    )
    assert torch.equal(torch.get_rng_state(), after_sample)
    torch.testing.assert_close(log_prob_by_hand, log_prob.detach(), rtol=1e-6, atol=1e-6)


def test_runtime_settings_belong_to_the_process_not_the_agent(monkeypatch):
    monkeypatch.setattr(speed, "_MALLOC_TUNED", False)
    make_agent(small_config("sac"), OBS, ACT, torch.device("cpu"))
    assert speed._MALLOC_TUNED is False  # building an agent changes no process-wide setting
    apply_runtime_settings(1)
    assert torch.get_num_threads() == 1
    assert speed._MALLOC_TUNED is (speed.sys.platform.startswith("linux"))


# ----------------------------------------------------------------------- the CLI and the run folder

RUN = [
    "Pendulum-v1",
    "--steps",
    "260",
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
]


def test_train_records_what_ran_and_an_old_config_resumes_as_auto(tmp_path):
    code, _, err = redq("train", *RUN, "--algo", "sac", "--runs-dir", tmp_path)
    assert code == 0, err
    run = only_run(tmp_path)
    config = json.loads((run / "config.json").read_text())
    assert config["kernels"] == "auto"  # what the user asked
    ran = {"asked": "auto", "ran": "fused", "why": None}
    assert json.loads((run / "status.json").read_text())["agent"]["kernels"] == ran
    latest = run / "checkpoints" / (run / "checkpoints" / "latest").read_text().strip()
    assert json.loads((latest / "meta.json").read_text())["agent"]["kernels"] == ran

    del config["kernels"]  # config.json as written before the setting existed
    (run / "config.json").write_text(json.dumps(config))
    assert config_from_record(config).kernels == "auto"
    code, _, err = redq("resume", run, "--steps", "280", "--quiet")
    assert code == 0, err
    status = json.loads((run / "status.json").read_text())
    assert status["step"] == 280 and status["agent"]["kernels"] == ran


def test_kernels_fused_on_an_unsupported_preset_is_one_line_exit_2(tmp_path):
    code, out, err = redq(
        "train", *RUN, "--algo", "droq", "--kernels", "fused", "--runs-dir", tmp_path
    )
    assert code == 2 and out == "" and err.strip().count("\n") == 0
    assert "--kernels fused cannot run" in err and "DroQ" in err
    assert not any(tmp_path.iterdir())  # nothing was created


def test_kernels_option_is_in_train_help_with_its_default():
    code, out, _ = redq("train", "--help")
    assert code == 0
    words = " ".join(out.split())  # the help column wraps
    entry = words[words.index("--kernels") :]
    default = entry[entry.index("[default:") : entry.index("]", entry.index("[default:")) + 1]
    # the default names what auto runs for each preset, as make_agent chooses it
    assert default.startswith("[default: auto (fused for sac and redq;"), default
    assert "autograd for droq, crossq" in default.replace("- ", "-"), default
    assert "status.json says which ran" in default, default
