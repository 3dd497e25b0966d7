"""The training loop: act, store, update G times, log, evaluate, checkpoint.

`Trainer.run` and `training_step` are Algorithm 1's outer loop (lines 2-4 and 13) read top to
bottom; line 1 is the agent's construction (algo/agent.py) and lines 5-12 its update, one file
per algorithm (algo/updates/). Everything else in this module is bookkeeping around it
(episodes, evaluations, checkpoints, exact resume).
"""

from __future__ import annotations

import csv
import time
from collections import deque
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from redq_cli.algo.buffer import ReplayBuffer
from redq_cli.algo.config import RunConfig
from redq_cli.algo.devices import pick_device
from redq_cli.algo.envs import ActionScaler, make_env
from redq_cli.algo.make_agent import make_agent
from redq_cli.errors import CheckpointCorrupt, RunError, describe, refuse_if_out_of_memory
from redq_cli.returns import RETURN_WINDOW, recent_mean
from redq_cli.runs.csv_logs import CsvLog, read_csv_rows
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.store import CheckpointStore, LoadedCheckpoint
from redq_cli.train import random_streams
from redq_cli.train.events import TrainEvents
from redq_cli.train.rollout import evaluate, evaluation_seeds
from redq_cli.train.stopping import StopFlag
from redq_cli.train.video import record_training_video

EPISODE_COLUMNS = ("step", "episode", "return", "length", "time_s")
EVAL_COLUMNS = ("step", "mean_return", "std_return", "episodes", "time_s")


@dataclass
class TrainResult:
    run_dir: Path
    step: int
    episodes: int
    interrupted: bool
    last100: Optional[float]
    best_eval: Optional[float]
    train_time_s: float
    agent: dict  # Agent.summary(): its update path (and CrossQ's batch-renorm phase)


class Trainer:
    """One run's env, agent, buffer and counters; `run` gets its session's listeners and stop
    flag."""

    def __init__(
        self, cfg: RunConfig, run_dir: Optional[Path] = None, recorded_kernels: Optional[str] = None
    ) -> None:
        """Build env, agent and buffer (a plain resume's `recorded_kernels`: make_agent); with
        `run_dir`, attach it."""
        self.cfg = cfg
        self.device = pick_device(cfg.device)
        self.env = make_env(cfg.env_id, cfg.env_kwargs)
        self.eval_env = make_env(
            cfg.env_id, cfg.env_kwargs
        )  # separate: never disturbs training episodes
        self.scaler = ActionScaler(self.env.action_space)
        obs_dim = self.env.observation_space.shape[0]
        act_dim = self.env.action_space.shape[0]
        # Seed before building networks so initial weights depend on --seed only.
        self.rng = random_streams.seed_streams(
            cfg.seed
        )  # random actions, minibatches, episode seeds
        # (in an order train/episode_seeds.py repeats to recover the seeds: change both together)
        with refuse_if_out_of_memory(
            f"the networks of --critic-hidden {','.join(map(str, cfg.critic_hidden))} -N "
            f"{cfg.n_critics}"
        ):
            self.agent = make_agent(cfg, obs_dim, act_dim, self.device, recorded_kernels)
        self.buffer = ReplayBuffer(cfg.buffer_size, obs_dim, act_dim)
        # counters and statistics (all saved in checkpoints)
        self.step = 0
        self.episode = 0
        self.updates = 0
        self.recent_returns: deque[float] = deque(maxlen=RETURN_WINDOW)
        self.best_eval: Optional[float] = None
        self.train_time_before = 0.0  # training seconds of earlier sessions
        self.session_start = time.monotonic()
        self.latest_scalars: dict[str, float] = {}
        self._pending: dict[str, torch.Tensor] = {}  # last update's scalars, still on the device
        self._first_step = 0  # step this session started at (for steps/s)
        self._last_live_read = float(
            "-inf"
        )  # monotonic time of the last live read-out (the first is at once)
        self._resumed = False  # restore() ran: the display is told the restored numbers
        self._saved_step: Optional[int] = None  # step of the newest checkpoint on disk
        self.obs: Optional[np.ndarray] = None  # None until the first episode begins
        self.episode_actions: list[np.ndarray] = []
        if run_dir is not None:
            self.attach(run_dir)

    def attach(self, run_dir: Path) -> None:
        """Write into `run_dir` from now on: the checkpoint store and the CSV logs (creates the
        CSVs).

        Separate from building so that `redq train` builds everything that can
        fail before it creates the run folder.
        """
        self.run_dir = Path(run_dir)
        paths = RunPaths(self.run_dir)
        self.store = CheckpointStore(
            self.run_dir, keep=self.cfg.keep, milestone_every=self.cfg.milestone_every
        )
        self.episodes_csv = CsvLog(paths.episodes_csv, EPISODE_COLUMNS)
        self.evals_csv = CsvLog(paths.evals_csv, EVAL_COLUMNS)

    # ------------------------------------------------------------------ the loop (Algorithm 1)
    def run(
        self,
        events: Optional[TrainEvents] = None,
        stop: Optional[StopFlag] = None,
        live_refresh_s: Optional[float] = None,
    ) -> TrainResult:
        """Train to cfg.steps, reporting to `events`, until done or `stop` is requested (then save
        and return).

        `live_refresh_s`: how often a live display wants fresh training scalars (None: only every
        log_every).
        """
        self.events, self.stop, self.live_refresh_s = (
            events or TrainEvents(),
            stop or StopFlag(),
            live_refresh_s,
        )
        cfg, agent = self.cfg, self.agent
        if self.obs is None:
            self.begin_episode()
        self.events.run_started(self.run_dir, cfg, self.step)
        if self._resumed:
            self.events.restored(self.restored_numbers())
        self.session_start = time.monotonic()
        while self.step < cfg.steps:  # lines 2 and 13: repeat until cfg.steps environment steps
            if self.training_step(agent):
                self.end_episode()
            self.after_step()
            if self.stop.requested:
                if self._saved_step != self.step:
                    self.save_checkpoint()
                return self.result(interrupted=True)
        if self._saved_step != self.step:
            self.save_checkpoint()
        return self.result(interrupted=False)

    def training_step(self, learner: Any) -> bool:
        """One environment step of Algorithm 1 with `learner` (the run's agent; `redq bench` and
        bench/ time others through this same step): act, step the env, store, update. True when the
        episode ended.
        """
        cfg = self.cfg
        # Line 3: one action a_t ~ pi(.|s_t) (uniform during the warm-up); observe r_t, s_{t+1}.
        if self.step < cfg.start_steps:
            action = self.rng.uniform(-1.0, 1.0, size=self.scaler.low.shape).astype(np.float32)
        else:
            action = learner.act(self.obs)
        env_action = self.scaler.to_env(action)
        next_obs, reward, terminated, truncated, _ = self.env.step(env_action)
        # Line 4: add (s_t, a_t, r_t, s_{t+1}) to D; bootstrapping is masked by `terminated` only.
        self.buffer.add(self.obs, action, reward, next_obs, terminated)
        self.episode_actions.append(env_action)
        self.episode_return += float(reward)
        self.obs = next_obs
        self.step += 1
        # Lines 5-12: G critic updates, each on a fresh minibatch, then the policy and alpha update.
        if self.step >= cfg.start_steps:
            minibatches = self.buffer.sample(self.rng, cfg.utd, cfg.batch_size, self.device)
            self._pending = learner.update(minibatches)
            self.updates += cfg.utd
        return bool(terminated or truncated)

    @property
    def pending_scalars(self) -> dict[str, torch.Tensor]:
        """The last update's scalars, still on the device (read them with collect_scalars)."""
        return self._pending

    # ------------------------------------------------------------------ episodes
    def begin_episode(self) -> None:
        self.episode_seed = int(self.rng.integers(0, 2**31 - 1))
        self.obs, _ = self.env.reset(seed=self.episode_seed)
        self.episode_actions = []
        self.episode_return = 0.0

    def end_episode(self) -> None:
        self.episode += 1
        self.recent_returns.append(self.episode_return)
        row = {
            "step": self.step,
            "episode": self.episode,
            "return": self.episode_return,
            "length": len(self.episode_actions),
            "time_s": round(self.train_time(), 3),
        }
        self.episodes_csv.append(row)
        self.events.episode_finished(row)
        self.begin_episode()

    # ------------------------------------------------------------------ periodic work
    def after_step(self) -> None:
        cfg = self.cfg
        self.events.progress(self.step)
        if (
            self._pending and self.step % cfg.log_every == 0
        ):  # one host sync every log_every steps, not per update
            self.events.scalars(self.step, self.collect_scalars())
        elif self._pending and self.live_refresh_s is not None:
            now = time.monotonic()
            if now - self._last_live_read >= self.live_refresh_s:
                self._last_live_read = now
                self.events.live_scalars(self.step, self.collect_scalars())
        is_best = False
        if cfg.eval_every and self.step % cfg.eval_every == 0:
            is_best = self.evaluate()
        milestone = cfg.milestone_every and self.step % cfg.milestone_every == 0
        if (
            is_best
            or milestone
            or (cfg.save_every and self.step % cfg.save_every == 0 and self.step < cfg.steps)
        ):
            self.save_checkpoint(is_best=is_best)
        if (
            cfg.video_every and self.step % cfg.video_every == 0
        ):  # own env and seed: no training RNG is touched
            video = record_training_video(
                self.run_dir, cfg, self.agent.policy, self.step, self.device, self.events.message
            )
            if video is not None:
                self.events.video_saved(self.step, video)

    def collect_scalars(self) -> dict[str, float]:
        """The last update's scalars as floats (one host sync); kept as `latest_scalars` for
        checkpoints."""
        values = {k: float(v) for k, v in self._pending.items()}
        values["alpha"] = float(self.agent.alpha)
        elapsed = max(time.monotonic() - self.session_start, 1e-9)
        values["steps_per_s"] = (self.step - self._first_step) / elapsed
        self.latest_scalars = values
        return values

    def evaluate(self) -> bool:
        """Deterministic episodes on the separate eval env; True if this is the best mean so far."""
        episodes = evaluate(
            self.eval_env,
            self.agent.policy,
            evaluation_seeds(self.cfg.seed, self.cfg.eval_episodes),
            self.device,
        )
        returns = np.array([e.ret for e in episodes])
        row = {
            "step": self.step,
            "mean_return": float(returns.mean()),
            "std_return": float(returns.std()),
            "episodes": len(returns),
            "time_s": round(self.train_time(), 3),
        }
        self.evals_csv.append(row)
        self.events.evaluated(row)
        improved = self.best_eval is None or row["mean_return"] > self.best_eval
        if improved:
            self.best_eval = row["mean_return"]
        return improved

    def train_time(self) -> float:
        return self.train_time_before + (time.monotonic() - self.session_start)

    def result(self, interrupted: bool) -> TrainResult:
        summary = TrainResult(
            self.run_dir,
            self.step,
            self.episode,
            interrupted,
            recent_mean(self.recent_returns),
            self.best_eval,
            self.train_time(),
            self.agent.summary(),
        )
        self.events.run_finished(summary.__dict__)
        return summary

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, is_best: bool = False) -> Path:
        if (
            self._pending
        ):  # the checkpoint keeps this step's scalars, so a resumed display starts from them
            self.collect_scalars()
        meta = {
            "config": self.cfg.to_json(),
            "episode": self.episode,
            "updates": self.updates,
            "train_time_s": self.train_time(),
            "best_eval": self.best_eval,
            "recent_returns": list(self.recent_returns),
            **random_streams.json_states(self.rng),
            "partial_episode": {"seed": self.episode_seed, "return": self.episode_return},
            "latest_scalars": self.latest_scalars,
            "agent": self.agent.summary(),
        }
        tensors = {"agent": self.agent.state_dict(), **random_streams.tensor_states()}
        actions = np.array(self.episode_actions, dtype=np.float32).reshape(
            -1, self.scaler.low.shape[0]
        )
        episode = {"actions": actions, "obs": np.asarray(self.obs, dtype=np.float32)}
        stop = getattr(
            self, "stop", None
        )  # set by run(); a save outside it has no signals to defer
        with stop.saving() if stop is not None else nullcontext():
            path = self.store.save(self.step, meta, tensors, episode, self.buffer, is_best=is_best)
        self._saved_step = self.step
        self.events.checkpoint_saved(self.step, path)
        return path

    def restore(self, loaded: LoadedCheckpoint, warn: Callable[[str], None] = print) -> None:
        """Continue exactly where `loaded` was taken: weights, optimizers, RNGs, buffer, env
        state."""
        meta = loaded.record()
        if not isinstance(loaded.tensors.get("agent"), dict):
            raise CheckpointCorrupt(f"{loaded.path / 'state.pt'} has no agent")
        random_streams.check_tensor_states(loaded.tensors, str(loaded.path / "state.pt"))
        if set(loaded.episode) != {"actions", "obs"}:
            raise CheckpointCorrupt(
                f"{loaded.path / 'episode.npz'} does not hold the partial episode"
            )
        self.agent.load_state_dict(loaded.tensors["agent"])
        random_streams.restore_streams(self.rng, meta.numpy_rng, meta.python_rng, loaded.tensors)
        self.store.restore_buffer(loaded, self.buffer)
        self.step, self.episode, self.updates = meta.step, meta.episode, meta.updates
        self.recent_returns = deque(meta.recent_returns, maxlen=RETURN_WINDOW)
        self.best_eval = meta.best_eval
        self.train_time_before = meta.train_time_s
        self.latest_scalars = dict(meta.latest_scalars)
        self._first_step = self._saved_step = self.step
        self._cut_logs_back()
        self.replay_partial_episode(meta.partial_episode, loaded.episode, warn)
        self._resumed = True

    def _cut_logs_back(self) -> None:
        """The CSV logs cut back to the restored step. They are judged apart from the checkpoint: a
        log that cannot be cut back is the run's problem (a RunError), never a reason to set the
        checkpoint aside as damaged (CheckpointStore.load_first sets aside only on
        CheckpointCorrupt)."""
        for log in (self.episodes_csv, self.evals_csv):
            try:
                log.truncate_after(self.step)
            except (OSError, ValueError, KeyError, csv.Error) as exc:
                raise RunError(
                    f"{log.path} cannot be cut back to step {self.step} ({describe(exc)}); "
                    "the checkpoints are left as they are"
                ) from None

    def restored_numbers(self) -> dict[str, Any]:
        """What a live display shows for a resumed run before its first new episode or
        evaluation."""
        evals = read_csv_rows(self.evals_csv.path)  # already cut back to the checkpoint's step
        return {
            "step": self.step,
            "episode": self.episode,
            "recent_returns": list(self.recent_returns),
            "last_eval": float(evals[-1]["mean_return"]) if evals else None,
            "best_eval": self.best_eval,
            "scalars": dict(self.latest_scalars),
        }

    def replay_partial_episode(
        self, partial: dict[str, Any], saved: dict[str, np.ndarray], warn: Callable[[str], None]
    ) -> None:
        """Box2D cannot be pickled: reset with the episode's seed and replay its actions."""
        self.episode_seed = int(partial["seed"])
        self.obs, _ = self.env.reset(seed=self.episode_seed)
        self.episode_actions = []
        for action in saved["actions"]:
            self.obs, _, _, _, _ = self.env.step(action)
            self.episode_actions.append(action)
        self.episode_return = float(partial["return"])
        if not np.array_equal(np.asarray(self.obs, dtype=np.float32), saved["obs"]):
            warn(
                "warning: replaying the interrupted episode did not reproduce its state; "
                "starting a fresh episode (the run is no longer bit-exact)"
            )
            self.begin_episode()
