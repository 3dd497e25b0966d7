"""A run's saved policy, loaded to be played: `redq eval`, `render`, `watch` and the Python API.

Loading
  `load_policy` builds the networks from the run's config.json and fills
  them from one checkpoint (`latest`, `best` or a step number) through the
  agent's own state layout (algo/make_agent.py's `build_networks`,
  algo/agent.py's `load_policy_and_critics`). It reads config.json, meta.json and state.pt
  only (torch.load with weights_only=True), through the checkpoint store,
  which keeps every path inside the run folder; the replay buffer is not
  read. Another process may be training the run, so nothing is changed: a
  damaged checkpoint is skipped with a warning for the previous complete
  one (a step asked for explicitly has no fallback). A study's record of a
  finished run has no checkpoints but its published final policy
  (runs/published.py: policy.pt, policy.json); it is read when the run has
  no checkpoint, for `latest` only, and has no critics (no Q bias). The policy runs on the
  CPU whatever device trained the run, in eval mode (no dropout; CrossQ's
  batch renormalization uses its running statistics).

Episodes
  Episode i (0-based) of E is reset with seed 10_000_000 + 1000 * SEED + i
  (rollout.evaluation_seeds), SEED being the caller's or, by default, the
  run's own seed: the seeds the training evaluations use. Actions are
  tanh(mean) unless stochastic; then they are sampled with a torch.Generator
  seeded with the episode's seed, so each episode depends on its own seed
  only, never on the others or their order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import numpy as np
import torch

from redq_cli.algo.agent import load_policy_and_critics
from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.devices import pick_device
from redq_cli.algo.envs import ActionScaler, make_env
from redq_cli.algo.make_agent import build_networks
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy
from redq_cli.errors import (
    CheckpointCorrupt,
    NotFinite,
    RunError,
    first_line,
    refuse_if_out_of_memory,
    warn_stderr,
)
from redq_cli.number_limits import check_number
from redq_cli.runs.folders import find_latest_run, require_run_dir
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.published import has_published_policy, load_published_state
from redq_cli.runs.reading import read_run_config
from redq_cli.runs.records import CheckpointMeta
from redq_cli.runs.store import CheckpointStore
from redq_cli.train.rollout import (
    Episode,
    evaluation_seeds,
    iter_episode,
    policy_actions,
    run_episode,
)


@dataclass
class Policy:
    """The policy (and critics, for the Q bias) of one checkpoint of a run, read-only.

    Call it on observations: `policy(obs)` gives the action(s) in the env's own bounds.
    """

    run_dir: Path
    config: RunConfig = field(repr=False)
    checkpoint: (
        Path  # the checkpoint folder the weights came from (after any fallback), or policy.pt
    )
    step: int  # environment steps trained when the weights were saved
    episode: int  # training episodes finished by then
    meta: Optional[CheckpointMeta] = field(repr=False)  # None for a published policy
    network: TanhGaussianPolicy = field(repr=False)
    critics: Optional[CriticEnsemble] = field(
        repr=False
    )  # None for a published policy (no critics kept)
    alpha: float  # exp(log alpha) at the checkpoint
    device: torch.device
    observation_space: Any  # gymnasium.spaces.Box of the run's env
    action_space: Any

    def __call__(
        self,
        obs: np.ndarray,
        deterministic: bool = True,
        generator: Optional[torch.Generator] = None,
    ) -> np.ndarray:
        """Action for one observation [obs_dim], or actions for a batch [B, obs_dim], in the env's
        bounds.

        Deterministic: tanh of the Gaussian mean. Otherwise a sample, its noise drawn
        from `generator` when given (else from torch's global random stream).
        """
        expected = tuple(self.observation_space.shape)
        try:  # a string, a dict or a ragged list is not an observation: say what is expected
            obs = np.asarray(obs, dtype=np.float32)
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                f"observations must be numbers of shape {expected} or "
                f"(batch, {expected[0]}), "
                f"got {type(obs).__name__} ({first_line(exc, 80)})"
            ) from None
        if obs.shape[-1:] != expected or obs.ndim not in (1, 2):
            raise ConfigError(
                f"observations must have shape {expected} or (batch, {expected[0]}), got "
                f"{obs.shape}"
            )
        if not np.isfinite(obs).all():  # the network would answer NaN, outside every action bound
            raise ConfigError("observations must be finite numbers (got NaN or infinity)")
        actions, _ = policy_actions(self.network, obs, self.device, deterministic, generator)
        if not np.isfinite(actions).all():
            raise NotFinite(
                f"the policy of {self.checkpoint} answers NaN actions for a finite observation"
            )
        return ActionScaler(self.action_space).to_env(actions)


def choose_run(
    run: Optional[Path], runs_dir: Path = Path("runs"), note: Callable[[str], None] = print
) -> Path:
    """RUN as given, or the most recently updated run under runs_dir (and say which)."""
    if run is not None:
        return require_run_dir(run)
    chosen = find_latest_run(runs_dir)
    note(f"using the most recently updated run: {chosen}")
    return chosen


def load_policy(
    run_dir: Path,
    which: str | int = "latest",
    device: str = "cpu",
    warn: Callable[[str], None] = warn_stderr,
) -> Policy:
    """The policy and critics of a run's checkpoint ('latest', 'best' or a step), read-only (module
    docstring)."""
    run_dir = require_run_dir(run_dir)
    device = str(
        pick_device(device)
    )  # an absent CUDA is said as such, not as every checkpoint unreadable
    cfg = read_run_config(run_dir)
    env = make_env(cfg.env_id, cfg.env_kwargs)
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    store = CheckpointStore(run_dir)
    with refuse_if_out_of_memory(f"the networks {RunPaths(run_dir).config} describes"):
        network, critics = build_networks(cfg, observation_space.shape[0], action_space.shape[0])
    if not store.checkpoints() and has_published_policy(run_dir):
        return _published(run_dir, cfg, which, network, device, observation_space, action_space)
    found: dict[str, Any] = {}

    def take_weights(loaded) -> None:
        found["meta"] = loaded.record()
        try:
            log_alpha = load_policy_and_critics(network, critics, loaded.tensors["agent"])
            found["alpha"] = float(log_alpha.exp())
        except (
            KeyError,
            TypeError,
            RuntimeError,
            ValueError,
        ) as exc:  # RuntimeError: shapes disagree
            raise CheckpointCorrupt(
                f"{loaded.path} does not hold weights of the network config.json describes "
                f"({first_line(exc)})"
            ) from None

    loaded = store.load_first(
        store.candidates(which, warn),
        device=device,
        with_buffer=False,
        warn=warn,
        apply=take_weights,
    )
    network.to(device).eval()
    critics.to(device).eval()
    refuse_non_finite(network, loaded.path)
    meta = found["meta"]
    return Policy(
        run_dir,
        cfg,
        loaded.path,
        meta.step,
        meta.episode,
        meta,
        network,
        critics,
        found["alpha"],
        torch.device(device),
        observation_space,
        action_space,
    )


def _published(
    run_dir: Path,
    cfg: RunConfig,
    which: str | int,
    network: TanhGaussianPolicy,
    device: str,
    observation_space,
    action_space,
) -> Policy:
    """The policy of a record that keeps only its published final policy (no critics)."""
    meta, state = load_published_state(run_dir)
    if str(which) not in ("latest", str(meta.step)):
        raise RunError(
            f"{run_dir} is a record that keeps only its final policy (step {meta.step}); "
            f"--checkpoint {which} is not there (use latest)"
        )
    try:
        network.load_state_dict(state["policy"])
        alpha = float(torch.as_tensor(state["log_alpha"]).exp())
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise CheckpointCorrupt(
            f"{meta.path} does not hold weights of the network config.json describes "
            f"({first_line(exc)})"
        ) from None
    network.to(device).eval()
    refuse_non_finite(network, meta.path)
    return Policy(
        run_dir,
        cfg,
        meta.path,
        meta.step,
        meta.episode,
        None,
        network,
        None,
        alpha,
        torch.device(device),
        observation_space,
        action_space,
    )


def refuse_non_finite(network: torch.nn.Module, source: Path) -> None:
    """NotFinite (exit 1) when the policy's weights hold NaN or infinity: every action it gives
    would be NaN, and every score of it "nan" (a run whose training diverged). Said before anything
    is played."""
    for name, tensor in network.state_dict().items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise NotFinite(
                f"the policy in {source} has weights that are not numbers "
                f"({name} holds NaN or "
                f"infinity: its training diverged); choose an earlier --checkpoint"
            )


def episode_seeds(policy: Policy, seed: Optional[int], episodes: int) -> list[int]:
    """The seeds of `episodes` episodes: the run's evaluation seeds, or those of `seed` when
    given."""
    return evaluation_seeds(policy.config.seed if seed is None else seed, episodes)


def play(
    env,
    policy: Policy,
    seed: int,
    stochastic: bool,
    record: bool = False,
    render: bool = False,
    on_frame=None,
) -> Episode:
    """One episode; a stochastic one draws from a generator seeded with the episode seed only."""
    return run_episode(
        env,
        policy.network,
        seed,
        policy.device,
        deterministic=not stochastic,
        generator=_episode_generator(seed, stochastic),
        record=record,
        render=render,
        on_frame=on_frame,
    )


def play_steps(env, policy: Policy, seed: int, stochastic: bool) -> Iterator[Episode]:
    """The episode `play` plays, yielded after the reset and after each step
    (rollout.iter_episode)."""
    return iter_episode(
        env,
        policy.network,
        seed,
        policy.device,
        deterministic=not stochastic,
        generator=_episode_generator(seed, stochastic),
    )


def _episode_generator(seed: int, stochastic: bool) -> Optional[torch.Generator]:
    return torch.Generator().manual_seed(seed) if stochastic else None


def check_counts(episodes: int, max_steps: Optional[int]) -> None:
    """ConfigError unless at least one episode is asked for and a --max-steps cut, if any, is
    positive."""
    if episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {episodes}")
    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"--max-steps must be at least 1, got {max_steps}")
    check_number("--episodes", episodes)  # the same ranges as the options, for the Python API too
    check_number("--max-steps", max_steps)
