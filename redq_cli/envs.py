"""Environment aliases, construction and action scaling.

The agent always acts in [-1, 1]^|A| (tanh-squashed); `ActionScaler` maps that
box affinely onto the environment's own bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from .config import ConfigError

# alias -> (Gymnasium id, kwargs the alias implies, default training steps from the report)
ENV_ALIASES: dict[str, tuple[str, dict[str, Any], int]] = {
    "lunar": ("LunarLander-v3", {"continuous": True}, 200_000),
    "bipedal": ("BipedalWalker-v3", {}, 500_000),
    "walker": ("BipedalWalker-v3", {}, 500_000),
}
DEFAULT_STEPS = 100_000  # any other Gymnasium id
SHORT_NAMES = {"LunarLander-v3": "LunarLander", "BipedalWalker-v3": "BipedalWalker"}
# Mean return of a uniform random policy, the 0 of `redq plot`'s normalised scores (1 is the solve threshold).
# Measured with `python bench/random_policy.py` (1000 episodes per env, seeds 0-999; standard errors 4.0 and 0.4).
RANDOM_POLICY_RETURNS = {"LunarLander-v3": -209.67, "BipedalWalker-v3": -98.78}


@dataclass(frozen=True)
class EnvSpec:
    env_id: str
    kwargs: dict[str, Any]
    default_steps: int


def resolve_env(name: str, extra_kwargs: Optional[dict[str, Any]] = None) -> EnvSpec:
    """Alias or Gymnasium id -> EnvSpec; unknown ids raise ConfigError listing the aliases."""
    import gymnasium as gym

    key = name.strip()
    if key.lower() in ENV_ALIASES:
        env_id, kwargs, steps = ENV_ALIASES[key.lower()]
        kwargs = dict(kwargs)
    else:
        if key not in gym.registry:
            raise ConfigError(
                f"unknown environment {name!r}; use an alias ({', '.join(ENV_ALIASES)}) "
                "or a registered Gymnasium id with continuous actions, e.g. Pendulum-v1")
        env_id, kwargs, steps = key, {}, DEFAULT_STEPS
    kwargs.update(extra_kwargs or {})
    return EnvSpec(env_id, kwargs, steps)


def short_name(env_id: str) -> str:
    """'LunarLander-v3' -> 'LunarLander', 'Pendulum-v1' -> 'Pendulum' (used in run names)."""
    return SHORT_NAMES.get(env_id, env_id.split("/")[-1].rsplit("-v", 1)[0])


def make_env(env_id: str, kwargs: Optional[dict[str, Any]] = None, render_mode: Optional[str] = None):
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
            "REDQ/SAC need continuous (Box) actions (for LunarLander use the 'lunar' alias)")
    if not (np.all(np.isfinite(env.action_space.low)) and np.all(np.isfinite(env.action_space.high))):
        env.close()
        raise ConfigError(f"{env_id} has unbounded actions; a tanh policy needs finite bounds")
    if len(env.observation_space.shape or ()) != 1:
        env.close()
        raise ConfigError(f"{env_id} observations must be flat vectors, got shape {env.observation_space.shape}")
    return env


def reward_threshold(env_id: str) -> Optional[float]:
    """The registered spec's solve threshold (LunarLander 200, BipedalWalker 300); None if it has none."""
    import gymnasium as gym

    try:
        return gym.spec(env_id).reward_threshold
    except gym.error.Error:  # not registered (a run folder of an env this install lacks)
        return None


def solve_threshold(env) -> Optional[float]:
    spec = getattr(env, "spec", None)
    return None if spec is None else spec.reward_threshold


class ActionScaler:
    """Affine map between the policy's [-1, 1] box and the env's [low, high]."""

    def __init__(self, action_space) -> None:
        self.low = action_space.low.astype(np.float64)
        self.high = action_space.high.astype(np.float64)

    def to_env(self, action: np.ndarray) -> np.ndarray:
        action = np.clip(action, -1.0, 1.0)
        return (self.low + (action + 1.0) * 0.5 * (self.high - self.low)).astype(np.float32)
