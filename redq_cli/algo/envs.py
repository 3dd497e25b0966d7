"""Environment aliases, construction and action scaling.

The agent always acts in [-1, 1]^|A| (tanh-squashed); `ActionScaler` maps that
box affinely onto the environment's own bounds.

gymnasium is imported inside the functions that build or look up envs: this module is on the
torch-free start (`redq --help`, option errors, `import redq_cli.api`), which should not pay for it.
"""

from __future__ import annotations

import difflib
import os
import warnings
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from redq_cli.algo.config import ConfigError
from redq_cli.errors import Warn, describe, warn_stderr

# pygame (Box2D's renderer) prints a banner to stdout when first imported; it would land in
# `--print-config > file.toml` and in --json output.
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# alias -> (Gymnasium id, kwargs the alias implies, default training steps from the report)
ENV_ALIASES: dict[str, tuple[str, dict[str, Any], int]] = {
    "lunar": ("LunarLander-v3", {"continuous": True}, 200_000),
    "bipedal": ("BipedalWalker-v3", {}, 500_000),
    "walker": ("BipedalWalker-v3", {}, 500_000),
}
DEFAULT_STEPS = 100_000  # any other Gymnasium id
SHORT_NAMES = {"LunarLander-v3": "LunarLander", "BipedalWalker-v3": "BipedalWalker"}
# Ids of our envs that older gym/Gymnasium releases registered (the report says "LunarLander-v2";
# the continuous lander was a separate id then) -> the name to use now. Registered ids are never
# rewritten.
RETIRED_IDS: dict[str, str] = {
    "lunarlander-v2": "lunar",
    "lunarlandercontinuous-v2": "lunar",
    "bipedalwalker-v2": "bipedal",
    "bipedalwalkerhardcore-v2": "BipedalWalkerHardcore-v3",
}


# Mean return of a uniform random policy, the 0 of `redq plot`'s normalised scores (1 is the solve
# threshold). Measured with `python bench/random_policy.py` (1000 episodes per env, seeds 0-999;
# standard errors 4.0 and 0.4).
RANDOM_POLICY_RETURNS = {"LunarLander-v3": -209.67, "BipedalWalker-v3": -98.78}


@dataclass(frozen=True)
class EnvSpec:
    env_id: str
    kwargs: dict[str, Any]
    default_steps: int
    name: str = ""  # the alias or id it was resolved from (a retired id's replacement)


def resolve_env(
    name: str, extra_kwargs: Optional[dict[str, Any]] = None, note: Warn = warn_stderr
) -> EnvSpec:
    """Alias or Gymnasium id -> EnvSpec. A retired id of our envs is mapped to its current name with
    a one-line `note`; an unknown name raises ConfigError with the nearest aliases and ids."""
    import gymnasium as gym

    key = name.strip()
    if key not in gym.registry and key.lower() in RETIRED_IDS:
        key = RETIRED_IDS[key.lower()]
        note(f"note: {name.strip()!r} is an id of an older gym release; using {key!r} instead")
    if key.lower() in ENV_ALIASES:
        key = key.lower()
        env_id, kwargs, steps = ENV_ALIASES[key]
        kwargs = dict(kwargs)
    else:
        if key not in gym.registry:
            raise ConfigError(unknown_env_message(name, gym.registry))
        env_id, kwargs, steps = key, {}, DEFAULT_STEPS
    kwargs.update(extra_kwargs or {})
    return EnvSpec(env_id, kwargs, steps, key)


def unknown_env_message(name: str, registered) -> str:
    """One line: the name, then the closest aliases and registered ids (difflib), then what is
    accepted."""
    candidates = {alias: alias for alias in ENV_ALIASES}
    candidates.update({env_id.lower(): env_id for env_id in registered})
    candidates.update({old: old for old in RETIRED_IDS})
    nearest = difflib.get_close_matches(name.strip().lower(), list(candidates), n=3, cutoff=0.6)
    suggestions = list(
        dict.fromkeys(candidates[n] if n not in RETIRED_IDS else RETIRED_IDS[n] for n in nearest)
    )
    hint = f"; did you mean {' or '.join(repr(s) for s in suggestions)}?" if suggestions else ""
    return (
        f"unknown environment {name!r}{hint} (use an alias: {', '.join(ENV_ALIASES)}, "
        "or a registered Gymnasium id with continuous actions, e.g. Pendulum-v1)"
    )


def short_name(env_id: str) -> str:
    """'LunarLander-v3' -> 'LunarLander', 'Pendulum-v1' -> 'Pendulum' (used in run names)."""
    return SHORT_NAMES.get(env_id, env_id.split("/")[-1].rsplit("-v", 1)[0])


def make_env(
    env_id: str, kwargs: Optional[dict[str, Any]] = None, render_mode: Optional[str] = None
):
    """Build the env and check it has a Box action space with finite bounds."""
    import gymnasium as gym

    try:
        env = gym.make(env_id, render_mode=render_mode, **(kwargs or {}))
    except TypeError as exc:  # a kwarg the env does not take
        raise ConfigError(f"cannot create {env_id} with {kwargs}: {exc}") from None
    except gym.error.Error as exc:
        raise ConfigError(f"cannot create {env_id}: {exc}") from None
    if not isinstance(env.action_space, gym.spaces.Box):
        env.close()
        raise ConfigError(
            f"{env_id} has a {type(env.action_space).__name__} action space; "
            "REDQ/SAC need continuous (Box) actions (for LunarLander use the 'lunar' alias)"
        )
    if not (
        np.all(np.isfinite(env.action_space.low)) and np.all(np.isfinite(env.action_space.high))
    ):
        env.close()
        raise ConfigError(f"{env_id} has unbounded actions; a tanh policy needs finite bounds")
    if len(env.observation_space.shape or ()) != 1:
        env.close()
        raise ConfigError(
            f"{env_id} observations must be flat vectors, got shape {env.observation_space.shape}"
        )
    if (
        type(env.unwrapped).__module__ == "gymnasium.envs.box2d.bipedal_walker"
    ):  # normal and hardcore
        from redq_cli.algo.box2d_world import (
            FreshWorldPerEpisode,  # imports Box2D: only for this env
        )

        env = FreshWorldPerEpisode(env)
    return env


def check_env_runs(env_id: str, kwargs: Optional[dict[str, Any]] = None) -> None:
    """Build the env, reset it and take one step: some bad kwargs only fail there (Pendulum's
    g=\"x\")."""
    env = make_env(env_id, kwargs)
    try:
        env.reset(seed=0)
        env.step(
            ((env.action_space.low + env.action_space.high) / 2).astype(env.action_space.dtype)
        )
    except Exception as exc:  # noqa: BLE001 - any failure here is the user's env settings
        raise ConfigError(
            f"{env_id} with {kwargs or {}} fails on its first step: {describe(exc)}"
        ) from None
    finally:
        env.close()


def make_env_with_render_mode(
    env_id: str,
    kwargs: Optional[dict[str, Any]],
    mode: str,
    purpose: str,
    max_steps: Optional[int] = None,
):
    """make_env in render mode `mode` ("rgb_array", "human"); ConfigError naming `purpose` if the
    env lacks the mode. `max_steps` cuts episodes short."""
    with (
        warnings.catch_warnings()
    ):  # gymnasium's own warning about the mode; the check below says it plainly
        warnings.filterwarnings("ignore", message=".*render_mode.*")
        env = make_env(env_id, kwargs, render_mode=mode)
    if mode not in (env.metadata.get("render_modes") or []):
        env.close()
        raise ConfigError(
            f"{env_id} cannot {purpose} (its render modes are "
            f"{env.metadata.get('render_modes') or 'none'}; {mode} is needed)"
        )
    return cut_episodes(env, max_steps)


def cut_episodes(env, max_steps: Optional[int]):
    """`env` with episodes cut after `max_steps` steps (`--max-steps` of eval and render); unchanged
    if None."""
    if max_steps is None:
        return env
    from gymnasium.wrappers import TimeLimit

    return TimeLimit(env, max_episode_steps=max_steps)


def reward_threshold(env_id: str) -> Optional[float]:
    """The registered spec's solve threshold (LunarLander 200, BipedalWalker 300); None if it has
    none."""
    import gymnasium as gym

    try:
        return gym.spec(env_id).reward_threshold
    except gym.error.Error:  # not registered (a run folder of an env this install lacks)
        return None


class ActionScaler:
    """Affine map between the policy's [-1, 1] box and the env's [low, high]."""

    def __init__(self, action_space) -> None:
        self.low = action_space.low.astype(np.float64)
        self.high = action_space.high.astype(np.float64)

    def to_env(self, action: np.ndarray) -> np.ndarray:
        action = np.clip(action, -1.0, 1.0)
        return (self.low + (action + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)
