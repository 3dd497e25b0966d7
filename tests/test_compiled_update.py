"""`--kernels compiled` (algo/kernels/compiled_update.py's whole-step parts) against the autograd
reference.

From the same seed, the reference agent (`--kernels autograd`, `Agent.update`) and a second agent
whose update runs on `whole_step_parts` run UPDATES updates on the same minibatches; after every
update their losses and all weights (policy, critics, target critics, log alpha), every optimizer's
Adam state and the critic-step count are compared (helpers.updated_agent and assert_same_history, as
for the fused implementation):

- eager (`compile=False`: the written-out Adam and torch.autograd.grad): 1e-5 relative, 1e-6
  absolute (the written-out Adam rounds differently from torch's fused CPU kernel);
- compiled (`torch.compile`, inductor's own fused loops): 1e-4 relative, 1e-5 absolute;
- the written-out Adam alone against torch.optim.Adam (fused) on random gradients: 1e-6.

DroQ's dropout draws come from the global stream in the reference's order, so DroQ matching at all
tolerances shows the random stream is consumed alike. CrossQ's snapshot holds the batch-renorm
buffers (running means and variances, call counters) of critics and policy, and its config is chosen
to reach every branch: G=2 with policy delay 3 puts policy steps both between two critic steps of
one env step and after the last, and a renorm warm-up of 3 calls has the later updates renormalize
(r and d in play). Then the choice itself: `--kernels compiled` builds it (CrossQ included, while
`auto` still picks autograd for CrossQ), refuses bf16 and --compile with one line (exit 2), is
recorded in status.json, and a plain `redq resume` keeps the implementation status.json records
while an explicit --kernels overrides it (an old run folder without the record resumes on what
config.json asks, as before).
"""

from __future__ import annotations

import json

import pytest
import torch
from conftest import TINY, redq
from helpers import ACT, OBS, assert_same_history, small_config, updated_agent

from redq_cli.algo.config import resolve_config
from redq_cli.algo.kernels.compiled_update import (
    COMPILED,
    adam_hyperparameters,
    adam_state,
    adam_step_,
    whole_step_parts,
)
from redq_cli.algo.make_agent import make_agent
from redq_cli.errors import ConfigError

UPDATES = 3
EAGER_TOL = dict(rtol=1e-5, atol=1e-6)
COMPILED_TOL = dict(rtol=1e-4, atol=1e-5)


UPDATES_CROSSQ = (
    4  # critic steps 1-8: policy steps after critic steps 3 and 6 (mid-update), renorm from call 4
)
CROSSQ_SETTINGS = dict(utd=2, policy_delay=3, renorm_warmup=3)


def small_cfg(preset: str):
    return small_config(
        preset, kernels="autograd", **(CROSSQ_SETTINGS if preset == "crossq" else {})
    )


def whole_step_update(agent, compile: bool):
    """The agent's own algorithm's update on the compiled implementation's parts."""
    parts = whole_step_parts(agent, agent.algorithm, compile=compile)
    return lambda batches: agent.algorithm.update(agent, batches, parts)


def run(preset: str, whole: bool, compile: bool = False) -> list[dict[str, torch.Tensor]]:
    """helpers.updated_agent's history of `preset` on the reference update or on the whole-step
    parts."""
    updates = UPDATES_CROSSQ if preset == "crossq" else UPDATES
    agent, history = updated_agent(
        small_cfg(preset),
        updates,
        update=lambda agent: whole_step_update(agent, compile) if whole else agent.update,
    )
    assert (
        not agent.policy.training and not agent.critic_ensemble.training or preset != "crossq"
    )  # eval at rest
    return history


@pytest.mark.parametrize("preset", ["sac", "redq", "droq", "crossq"])
def test_the_eager_whole_update_computes_the_reference_update(preset):
    assert_same_history(run(preset, whole=True), run(preset, whole=False), **EAGER_TOL)


def test_the_crossq_comparison_reaches_renormalization_and_both_policy_step_places():
    """The CrossQ case above is not vacuous: its buffers move, the renorm phase is reached, and the
    policy (and alpha) stepped in the middle of an env step's update as well as at its end."""
    history = run("crossq", whole=False)
    calls = [h["critics.renorms.1.calls"] for h in history]
    assert [int(c) for c in calls] == [2, 4, 6, 8] and int(calls[-1]) > CROSSQ_SETTINGS[
        "renorm_warmup"
    ]
    assert not torch.equal(
        history[0]["critics.renorms.1.running_var"], history[-1]["critics.renorms.1.running_var"]
    )
    assert [int(h["policy.trunk.0.calls"]) for h in history] == [
        0,
        1,
        2,
        2,
    ]  # steps after critic steps 3 and 6
    assert not torch.equal(history[1]["log_alpha"], history[2]["log_alpha"])


@pytest.mark.slow  # compiling costs a minute or more per preset on two cores
@pytest.mark.parametrize("preset", ["sac", "redq", "droq", "crossq"])
def test_the_compiled_whole_update_computes_the_reference_update(preset):
    """DroQ: dropout draws inside the compiled programs; REDQ: the subset draws between them;
    CrossQ: the renorm buffers written inside the programs, the modes switched between them."""
    assert_same_history(
        run(preset, whole=True, compile=True), run(preset, whole=False), **COMPILED_TOL
    )


def test_kernels_compiled_builds_the_whole_update_and_records_it():
    cfg = resolve_config("sac", hidden=(32, 32), kernels="compiled")
    agent = make_agent(cfg, OBS, ACT, torch.device("cpu"))
    assert agent.implementation is COMPILED
    assert agent.summary()["kernels"] == {
        "asked": "compiled",
        "ran": "compiled",
        "why": "asked for with --kernels compiled",
    }
    assert agent.update_path.startswith("compiled: ")
    default = make_agent(resolve_config("sac", hidden=(32, 32)), OBS, ACT, torch.device("cpu"))
    assert default.kernel_choice.ran == "fused"  # compiled is opt-in


def test_kernels_compiled_builds_crossq_and_auto_still_picks_autograd_for_it():
    agent = make_agent(
        resolve_config("crossq", hidden=(32, 32), kernels="compiled"), OBS, ACT, torch.device("cpu")
    )
    assert agent.implementation is COMPILED and agent.kernel_choice.ran == "compiled"
    default = make_agent(resolve_config("crossq", hidden=(32, 32)), OBS, ACT, torch.device("cpu"))
    assert (
        default.kernel_choice.ran == "autograd"
    )  # compiled is opt-in: auto runs stay bit-identical


@pytest.mark.parametrize(
    "preset, extra, why",
    [
        ("crossq", {"precision": "bf16"}, "fp32 only"),
        ("sac", {"precision": "bf16"}, "fp32 only"),
        ("droq", {"compile": True}, "--compile"),
    ],
)
def test_kernels_compiled_refuses_what_it_cannot_run(preset, extra, why):
    with pytest.raises(
        ConfigError, match=f"--kernels compiled cannot run this configuration: .*{why}"
    ):
        resolve_config(preset, kernels="compiled", **extra)


def test_the_cli_refuses_compiled_bf16_in_one_line(tmp_path):
    code, out, err = redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "crossq",
        "--kernels",
        "compiled",
        "--precision",
        "bf16",
        "--runs-dir",
        tmp_path,
        *TINY,
    )
    assert code == 2 and "--kernels compiled cannot run this configuration" in err
    assert len(err.strip().splitlines()) == 1 and not any(tmp_path.iterdir())


def recorded(run) -> dict:
    return json.loads((run / "status.json").read_text())["agent"]["kernels"]


def train_sac(runs_dir, *extra):
    redq(
        "train",
        "Pendulum-v1",
        "--algo",
        "sac",
        "--steps",
        "270",
        "--save-every",
        "0",
        "--eval-every",
        "0",
        "--name",
        "run",
        "--runs-dir",
        runs_dir,
        *TINY,
        *extra,
        check=True,
    )
    return runs_dir / "run"


def test_a_plain_resume_keeps_the_recorded_implementation_and_kernels_overrides_it(tmp_path):
    run = train_sac(tmp_path)
    assert recorded(run)["ran"] == "fused"  # auto
    status = json.loads((run / "status.json").read_text())
    status["agent"]["kernels"]["ran"] = (
        "autograd"  # as if `auto` had picked autograd when the run began
    )
    (run / "status.json").write_text(json.dumps(status))
    redq("resume", run, "--steps", "280", "--quiet", check=True)
    assert recorded(run) == {
        "asked": "auto",
        "ran": "autograd",
        "why": "kept from the run's status.json at resume",
    }
    redq("resume", run, "--steps", "290", "--kernels", "fused", "--quiet", check=True)
    assert recorded(run)["ran"] == "fused"
    status = json.loads((run / "status.json").read_text())
    del status[
        "agent"
    ]  # a run folder from before the record: config.json's `kernels` decides, as before
    (run / "status.json").write_text(json.dumps(status))
    redq("resume", run, "--steps", "300", "--quiet", check=True)
    assert (
        recorded(run)["ran"] == "fused"
        and json.loads((run / "config.json").read_text())["kernels"] == "fused"
    )


@pytest.mark.slow  # compiles in the training process
def test_train_and_resume_on_kernels_compiled(tmp_path):
    run = train_sac(tmp_path, "--kernels", "compiled")
    assert recorded(run)["ran"] == "compiled"
    redq("resume", run, "--steps", "290", "--quiet", check=True)
    assert recorded(run)["ran"] == "compiled"
    redq("resume", run, "--steps", "300", "--kernels", "autograd", "--quiet", check=True)
    assert (
        recorded(run)["ran"] == "autograd"
    )  # the same checkpoint layout: a run may switch at resume


def test_the_written_out_adam_is_torchs_adam():
    torch.manual_seed(1)
    params = [torch.nn.Parameter(torch.randn(4, 5)), torch.nn.Parameter(torch.randn(3))]
    mine = [p.detach().clone() for p in params]
    reference = torch.optim.Adam(params, lr=1e-2, betas=(0.5, 0.999), fused=True)
    shadow = torch.optim.Adam([torch.nn.Parameter(p) for p in mine], lr=1e-2, betas=(0.5, 0.999))
    state = adam_state(shadow, shadow.param_groups[0]["params"])
    for _ in range(5):
        grads = [torch.randn_like(p) for p in params]
        for p, g in zip(params, grads):
            p.grad = g.clone()
        reference.step()
        adam_step_(shadow.param_groups[0]["params"], grads, state, *adam_hyperparameters(shadow))
    for p, q in zip(params, shadow.param_groups[0]["params"]):
        torch.testing.assert_close(q.detach(), p.detach(), rtol=1e-6, atol=1e-6)
    # the state it wrote is torch's layout: a plain Adam carries on from it
    assert float(shadow.state[shadow.param_groups[0]["params"][0]]["step"]) == 5.0
