"""Presets, experiment ids and validation messages."""

import pytest

from redq_cli.algo.config import (
    ConfigError,
    RunConfig,
    experiment_id,
    parse_alpha,
    parse_env_kwargs,
    resolve_config,
)


@pytest.mark.parametrize(
    "algo, kw, expected",
    [
        ("sac", {"alpha": 0.05}, "SAC_alpha0.05"),
        ("sac", {"alpha": 0.2}, "SAC_alpha0.2"),
        ("redq", {"alpha": 0.05, "n_critics": 5, "utd": 5}, "REDQ_alpha0.05_N5_G5_M2"),
        ("redq", {"alpha": 0.05}, "REDQ_alpha0.05_N10_G20_M2"),
        ("redq", {"alpha": None}, "REDQ_alphaauto_N10_G20_M2"),
        ("droq", {"alpha": 0.2}, "DROQ_alpha0.2"),
        ("sac", {"alpha": 0.2, "utd": 5}, "SAC_alpha0.2_N2_G5_M2"),
    ],
)
def test_experiment_ids_follow_table1(algo, kw, expected):
    assert experiment_id(resolve_config(algo, **kw)) == expected


def test_presets_and_overrides():
    sac = resolve_config("sac")
    assert (sac.n_critics, sac.m_subset, sac.utd) == (2, 2, 1)
    redq = resolve_config("redq", n_critics=5, utd=5)
    assert (redq.n_critics, redq.m_subset, redq.utd) == (5, 2, 5)
    assert (
        redq.policy_hidden == redq.critic_hidden == (256, 256)
        and redq.lr == 3e-4
        and redq.batch_size == 256
    )
    assert redq.buffer_size == 1_000_000 and redq.gamma == 0.99 and redq.start_steps == 5000
    assert redq.tau == pytest.approx(1 - 0.995)


@pytest.mark.parametrize(
    "kw, fragment",
    [
        ({"n_critics": 2, "m_subset": 3}, "cannot exceed -N"),
        ({"n_critics": 0, "m_subset": 1}, "-N"),
        ({"utd": 0}, "-G"),
        ({"steps": 0}, "--steps"),
        ({"batch_size": 6000}, "--batch-size"),
        ({"precision": "fp8"}, "--precision"),
    ],
)
def test_validation_messages(kw, fragment):
    with pytest.raises(ConfigError, match=fragment):
        resolve_config("redq", **kw)


def test_alpha_parsing():
    assert parse_alpha("auto") is None and parse_alpha("0.2") == 0.2
    for bad in ("0", "-1", "nan", "x"):
        with pytest.raises(ConfigError, match="--alpha"):
            parse_alpha(bad)


def test_env_kwargs_parse_json_scalars():
    assert parse_env_kwargs(["gravity=-9.5", "enable_wind=true", "mode=x"]) == {
        "gravity": -9.5,
        "enable_wind": True,
        "mode": "x",
    }
    with pytest.raises(ConfigError):
        parse_env_kwargs(["novalue"])


def test_config_json_round_trip():
    cfg = resolve_config("redq", n_critics=5, utd=5, alpha=0.05, hidden=(64, 32))
    again = RunConfig.from_json(cfg.to_json())
    assert again == cfg and again.to_json()["experiment_id"] == "REDQ_alpha0.05_N5_G5_M2"
