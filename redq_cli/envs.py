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


def check_env_runs(env_id: str, kwargs: Optional[dict[str, Any]] = None) -> None:
    """Build the env, reset it and take one step: some bad kwargs only fail there (Pendulum's g=\"x\")."""
    env = make_env(env_id, kwargs)
    try:
        env.reset(seed=0)
        env.step(((env.action_space.low + env.action_space.high) / 2).astype(env.action_space.dtype))
    except Exception as exc:  # noqa: BLE001 - any failure here is the user's env settings
        raise ConfigError(f"{env_id} with {kwargs or {}} fails on its first step: {type(exc).__name__}: "
                          f"{str(exc).splitlines()[0][:160] if str(exc) else ''}") from None
    finally:
        env.close()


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
