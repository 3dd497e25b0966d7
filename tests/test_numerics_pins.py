"""Short fixed-seed runs of every preset pinned: a changed update fails here, float noise does not.

The runs are bench/numerics_guard.py's (Pendulum-v1, 16x16 networks, 600 env
steps of which 400 with updates, batch 32, -N/-G capped at 3/2 with the
preset's M, one torch thread, the final checkpoint), trained in-process
through `redq_cli.cli.main`. Pinned: the three training-episode returns, the
two evaluation returns, log alpha, sum and sum of squares of policy, critic
ensemble and target ensemble, four fixed elements of the policy's and of the
critic ensemble's first layer weights.

How the pins were produced (torch 2.13.0 CPU, AVX-512 machine):

    python bench/numerics_guard.py --print-pins     # paste its PINS block below

Renew them only after a change that is meant to change the numbers (a new
default, a deliberate change of the update, a new preset: a preset without
pins fails here) and say so in the commit; a refactor must pass unchanged
(and bench/numerics_guard.py --baseline <rev> shows it bit-identical).

Tolerances, from measurements (bench/numerics_guard.py's runs, the relative
deviation from these pins, worst over presets and statistics):
- float noise: 2 torch threads instead of 1: 0 (these networks are below
  torch's parallel thresholds); another CPU emulated by ATen kernels for AVX2
  (ATEN_CPU_CAPABILITY=avx2, MKL_ENABLE_INSTRUCTIONS=AVX2): weights 2.2e-7,
  returns 9e-9; non-vectorised ATen and SSE4.2 MKL (=default, =SSE4_2):
  weights 5.8e-7, returns 1.8e-8; the policy gradient through autograd instead
  of algo/kernels/policy_gradient.py (same maths, other rounding): weights 3.4e-7, returns
  3e-9; log alpha started 1e-7 off: weights 1.3e-7 (log alpha 8.6e-7),
  returns 6e-9.
- so: weight statistics rel 5e-5 (about 100x the worst noise), returns
  rel 1e-5 (over 500x), both with abs 1e-7.
- broken updates (each made temporarily in the update, now redq_cli/algo/updates/redq.py, then this
  file run): all fail, with 11-19 of the 20 statistics of a preset outside
  their tolerance: one polyak step more (sac, redq, droq fail), the last M
  of the permutation as the target subset instead of the first (redq fails;
  sac and droq have M = N, where the subset is every critic), the policy
  step on the first minibatch instead of the last (redq, droq fail; sac has
  G = 1, one minibatch), the Adam learning rate +1% and +0.1%, tau +1%
  (sac, redq, droq fail). Measured on the same runs for the first four
  breaks: in every preset a break reaches, its most-moved weight statistic
  moved 7.5e-3 relative or more (least: other target subset, redq) and its
  most-moved return 5e-5 or more (least: one polyak step more, droq): over
  100x the tolerances above, which are over 80x the float noise.
"""

from __future__ import annotations

import sys

import pytest
from conftest import ROOT

from redq_cli.algo.config import PRESETS
from redq_cli.cli import main

sys.path.insert(0, str(ROOT / "bench"))
from numerics_guard import pin_run_args, pin_statistics  # noqa: E402

RETURNS_RTOL = 1e-5
WEIGHTS_RTOL = 5e-5
ATOL = 1e-7

# CrossQ on another real CPU. The pins above come from an Intel Xeon (AVX-512, AMX). On an AMD EPYC
# (AVX2, real, not emulated), same torch, the crossq run moved further than the emulated AVX2 above
# predicts. Its returns moved up to 7.9e-4 relative (eval), log alpha and the sums up to 1.4e-4, and
# single first-layer weights up to 0.006 absolute (0.24 relative for one near 0). CrossQ's batch
# renormalisation over the joint batch carries each rounding on into the next update. sac, redq and
# droq stayed inside the tolerances above. So crossq is held to 5e-3 relative (over 6x what that CPU
# showed) on its returns, log alpha and sums, and its single weights are not compared. Whether a
# broken crossq update still fails at 5e-3 was not measured again.
CROSS_CPU_RTOL = {"crossq": 5e-3}
UNSTABLE_ACROSS_CPUS = {"crossq": ("policy_first_layer", "critic_first_layer")}

PINS = {
    "sac": {
        "episode_returns": [-1084.5750200171558, -1271.81695790853, -1185.0887798922167],
        "eval_returns": [-1347.704884540538, -1070.8800259045818],
        "log_alpha": -0.12177687883377075,
        "policy_sum": -4.85538796603214,
        "policy_sum_sq": 12.931363981145742,
        "critic_ensemble_sum": 42.41501410130877,
        "critic_ensemble_sum_sq": 40.62645773650289,
        "target_ensemble_sum": 23.622578884940594,
        "target_ensemble_sum_sq": 31.509466536770745,
        "policy_first_layer": [
            0.03278660029172897,
            0.1537211835384369,
            0.35015958547592163,
            0.025712966918945312,
        ],
        "critic_first_layer": [
            -0.4840207099914551,
            0.24926096200942993,
            0.5964027643203735,
            -0.61496502161026,
        ],
    },
    "redq": {
        "episode_returns": [-1084.5750200171558, -1165.1838621036416, -1718.2452939160269],
        "eval_returns": [-1320.7222408614327, -1012.5396169982376],
        "log_alpha": -0.12173478305339813,
        "policy_sum": -4.816267980728298,
        "policy_sum_sq": 12.955123840097661,
        "critic_ensemble_sum": 96.9267124615726,
        "critic_ensemble_sum_sq": 92.66282361229031,
        "target_ensemble_sum": 76.87423443849548,
        "target_ensemble_sum_sq": 74.69463433628222,
        "policy_first_layer": [
            0.02880827523767948,
            0.15793117880821228,
            0.34757760167121887,
            0.027718257158994675,
        ],
        "critic_first_layer": [
            -0.6631821990013123,
            0.10985692590475082,
            0.5756659507751465,
            -0.8402166366577148,
        ],
    },
    "droq": {
        "episode_returns": [-1084.5750200171558, -1226.3901830759837, -1622.8296342352014],
        "eval_returns": [-1320.8149662621984, -1172.0540069855952],
        "log_alpha": -0.12198448926210403,
        "policy_sum": -4.817642857320607,
        "policy_sum_sq": 12.96414407347345,
        "critic_ensemble_sum": 68.94303783518262,
        "critic_ensemble_sum_sq": 100.40593625414388,
        "target_ensemble_sum": 68.88487237211666,
        "target_ensemble_sum_sq": 96.42084786559836,
        "policy_first_layer": [
            0.027009744197130203,
            0.1502840220928192,
            0.3549135625362396,
            0.034405581653118134,
        ],
        "critic_first_layer": [
            -0.23985177278518677,
            0.5674542188644409,
            0.48482877016067505,
            -0.4384453296661377,
        ],
    },
    "crossq": {
        "episode_returns": [-1084.5750200171558, -1329.745415871527, -1165.7326224671247],
        "eval_returns": [-1336.9325570798446, -1151.828964748432],
        "log_alpha": -0.13772864639759064,
        "policy_sum": 457.28499165779795,
        "policy_sum_sq": 53231.83732189572,
        "critic_ensemble_sum": 1359.008030614903,
        "critic_ensemble_sum_sq": 482944.34687083197,
        "target_ensemble_sum": 0,
        "target_ensemble_sum_sq": 0,
        "policy_first_layer": [
            0.013197707943618298,
            0.17561091482639313,
            0.31028035283088684,
            -0.001864903373643756,
        ],
        "critic_first_layer": [
            -0.18226245045661926,
            0.36321336030960083,
            0.3306772708892822,
            -0.44965240359306335,
        ],
    },
}


def deviations(pinned: dict, got: dict, preset: str = "") -> list[str]:
    """Every statistic outside its tolerance, as 'name: pinned vs got (relative deviation)'."""
    out = []
    assert got.keys() == pinned.keys(), (
        f"statistics {sorted(got)} vs pinned {sorted(pinned)}: renew the pins"
    )
    for name, expected in pinned.items():
        if name in UNSTABLE_ACROSS_CPUS.get(preset, ()):
            continue
        rtol = CROSS_CPU_RTOL.get(
            preset, RETURNS_RTOL if name.endswith("returns") else WEIGHTS_RTOL
        )
        values, wanted = (
            (got[name], expected) if isinstance(expected, list) else ([got[name]], [expected])
        )
        if len(values) != len(wanted):
            out.append(f"{name}: {len(wanted)} values pinned, {len(values)} now")
            continue
        for index, (value, want) in enumerate(zip(values, wanted)):
            if value != pytest.approx(want, rel=rtol, abs=ATOL):
                out.append(
                    f"{name}[{index}]: pinned {want!r}, now {value!r} "
                    f"(relative {abs(value - want) / max(abs(want), 1e-30):.2g}, "
                    f"tolerance {rtol:g})"
                )
    return out


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_short_run_matches_its_pins(preset, tmp_path):
    assert preset in PINS, (
        f"preset {preset} has no pins: run `python bench/numerics_guard.py --print-pins`"
    )
    shape = (PRESETS[preset].n_critics, PRESETS[preset].m_subset, PRESETS[preset].utd)
    assert main(pin_run_args(preset, shape, tmp_path)) == 0
    problems = deviations(PINS[preset], pin_statistics(tmp_path / preset), preset)
    assert not problems, f"{preset}: {len(problems)} pinned statistics moved:\n" + "\n".join(
        problems
    )


def test_pins_flag_a_moved_statistic():
    """The comparison itself: the pins pass against themselves and a move just past the tolerance
    fails."""
    pinned = PINS["sac"]
    assert deviations(pinned, pinned) == []
    moved = {
        **pinned,
        "policy_sum": pinned["policy_sum"] * (1 + 2 * WEIGHTS_RTOL),
        "eval_returns": [
            pinned["eval_returns"][0] * (1 + 2 * RETURNS_RTOL),
            pinned["eval_returns"][1],
        ],
    }
    assert [p.split(":")[0] for p in deviations(pinned, moved)] == [
        "eval_returns[0]",
        "policy_sum[0]",
    ]


def test_crossq_is_held_to_its_cross_cpu_tolerance():
    """crossq: a sum moved past 5e-3 fails, one moved within it passes, its single weights are not
    compared."""
    pinned, rtol = PINS["crossq"], CROSS_CPU_RTOL["crossq"]
    within = {
        **pinned,
        "critic_ensemble_sum": pinned["critic_ensemble_sum"] * (1 + rtol / 2),
        "policy_first_layer": [w + 0.01 for w in pinned["policy_first_layer"]],
    }
    assert deviations(pinned, within, "crossq") == []
    past = {**pinned, "critic_ensemble_sum": pinned["critic_ensemble_sum"] * (1 + 2 * rtol)}
    assert [p.split(":")[0] for p in deviations(pinned, past, "crossq")] == [
        "critic_ensemble_sum[0]"
    ]
