"""`redq eval`: score a run's saved policy; optionally measure the critics' Q bias.

Loading
  The networks are built from the run's config.json and filled from one
  checkpoint (`--checkpoint latest|best|STEP`), reading only meta.json and
  state.pt (torch.load with weights_only=True); the replay buffer is not read.
  Evaluation runs on the CPU whatever device trained the run.

Episodes
  Episode i (0-based) of E is reset with seed 10_000_000 + 1000 * SEED + i
  (rollout.evaluation_seeds), SEED being `--seed` or, by default, the run's own
  seed: the same seeds the training evaluations use, so at a step where
  training evaluated, `--episodes <eval_episodes>` reproduces that evals.csv
  row. Actions are tanh(mean) unless `--stochastic`; then they are sampled
  with a torch.Generator seeded with the episode's seed. Each episode depends
  on its own seed only, never on the others or their order.
  Summary: mean, std (population, ddof 0), min, max of the returns, mean length,
  and the share of episodes whose return is >= the env's solve threshold
  (the Gymnasium spec's reward_threshold: 200 LunarLander, 300 BipedalWalker;
  null when the env has none).

Q bias (`--bias`), after the REDQ paper's analysis
  For each evaluated episode with steps t = 0..T-1 (state s_t, policy action
  a_t in [-1, 1]^|A|, reward r_t):
    G_{T-1} = r_{T-1},   G_t = r_t + gamma * (G_{t+1} - alpha * log pi(a_{t+1} | s_{t+1}))
  is the soft Monte Carlo return-to-go, the quantity the critics are trained
  to estimate (gamma from config.json, alpha = exp(log_alpha) at the
  checkpoint). The entropy term needs sampled actions, so it is included only
  with `--stochastic` (the paper's setting); with deterministic actions it is
  left out (log pi of tanh(mean) is no sample) and G_t is the plain discounted
  return; the result says which ("entropy_bonus").
  Q_t is the mean over the N online critics of Q_i(s_t, a_t), in eval mode
  (no dropout).
  Pairs used: every step of an episode that terminated (its return-to-go is
  complete); in an episode cut off by a time limit (or --max-steps) the critics
  value the future past the cut, which G does not see, so only steps with
  gamma^(T - t) <= 0.01 are used (gamma = 0.99: t <= T - 459).
  Over all used pairs of all episodes pooled, with Gbar = mean of G_t:
    normalised bias b_t = (Q_t - G_t) / |Gbar|
  and the result reports mean(b), std(b) (population, ddof 0), the number of
  pairs, mean Q and Gbar. They are null when no pair qualifies or Gbar == 0.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

import numpy as np
import torch

from redq_cli.algo.agent import build_networks
from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.algo.envs import make_env, reward_threshold
from redq_cli.algo.nets import CriticEnsemble, TanhGaussianPolicy
from redq_cli.analysis.rollout import Episode, evaluation_seeds, iter_episode, run_episode
from redq_cli.errors import CheckpointCorrupt, RunError, first_line, refuse_if_out_of_memory
from redq_cli.formatting import now_iso
from redq_cli.runs.records import CheckpointMeta
from redq_cli.runs.files import find_latest_run, require_run_dir, warn_stderr, write_atomic
from redq_cli.runs.paths import RunPaths
from redq_cli.runs.store import CheckpointStore

BIAS_TAIL = 0.01  # a truncated episode's step t is used when gamma^(T - t) <= BIAS_TAIL


# ---------------------------------------------------------------------------- loading a run's agent

@dataclass
class LoadedAgent:
    run_dir: Path
    cfg: RunConfig
    checkpoint: Path
    meta: CheckpointMeta
    policy: TanhGaussianPolicy
    critics: CriticEnsemble
    alpha: float
    device: torch.device

    @property
    def step(self) -> int:
        return self.meta.step

    @property
    def episode(self) -> int:
        """Training episodes finished when the checkpoint was taken."""
        return self.meta.episode


def choose_run(run: Optional[Path], runs_dir: Path = Path("runs"), note: Callable[[str], None] = print) -> Path:
    """RUN as given, or the most recently updated run under runs_dir (and say which)."""
    if run is not None:
        return require_run_dir(run)
    chosen = find_latest_run(runs_dir)
    note(f"using the most recently updated run: {chosen}")
    return chosen


def load_agent(run_dir: Path, which: str = "latest", device: str = "cpu",
               warn: Callable[[str], None] = warn_stderr) -> LoadedAgent:
    """The policy and critics of a run's checkpoint ('latest', 'best' or a step), read-only.

    Another process may be training the run, so nothing is changed: a damaged
    checkpoint is skipped with a warning for the previous complete one (a step
    number asked for explicitly has no fallback).
    """
    from redq_cli.train.session import load_run_config

    run_dir = require_run_dir(run_dir)
    cfg = load_run_config(run_dir)
    env = make_env(cfg.env_id, cfg.env_kwargs)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    env.close()
    store = CheckpointStore(run_dir)
    with refuse_if_out_of_memory(f"the networks {RunPaths(run_dir).config} describes"):
        policy, critics = build_networks(cfg, obs_dim, act_dim)
    found: dict[str, Any] = {}

    def take_weights(loaded) -> None:
        found["meta"] = loaded.record()
        try:
            state = loaded.tensors["agent"]
            policy.load_state_dict(state["policy"])
            critics.load_state_dict(state["critic_ensemble"])
            found["alpha"] = float(torch.as_tensor(state["log_alpha"]).exp())
        except (KeyError, TypeError, RuntimeError, ValueError) as exc:  # RuntimeError: shapes disagree
            raise CheckpointCorrupt(f"{loaded.path} does not hold weights of the network config.json describes "
                                    f"({first_line(exc)})") from None

    loaded = store.load_first(store.candidates(which, warn), device=device, with_buffer=False, warn=warn,
                              apply=take_weights)
    policy.to(device).eval()
    critics.to(device).eval()
    return LoadedAgent(run_dir, cfg, loaded.path, found["meta"], policy, critics, found["alpha"], torch.device(device))


def episode_seeds(agent: LoadedAgent, seed: Optional[int], episodes: int) -> list[int]:
    return evaluation_seeds(agent.cfg.seed if seed is None else seed, episodes)


def play(env, agent: LoadedAgent, seed: int, stochastic: bool, record: bool = False, render: bool = False,
         on_frame=None) -> Episode:
    """One episode; a stochastic one draws from a generator seeded with the episode seed only."""
    return run_episode(env, agent.policy, seed, agent.device, deterministic=not stochastic,
                       generator=_episode_generator(seed, stochastic), record=record, render=render,
                       on_frame=on_frame)


def play_steps(env, agent: LoadedAgent, seed: int, stochastic: bool) -> Iterator[Episode]:
    """The episode `play` plays, yielded after the reset and after each step (rollout.iter_episode)."""
    return iter_episode(env, agent.policy, seed, agent.device, deterministic=not stochastic,
                        generator=_episode_generator(seed, stochastic))


def _episode_generator(seed: int, stochastic: bool) -> Optional[torch.Generator]:
    return torch.Generator().manual_seed(seed) if stochastic else None


def check_counts(episodes: int, max_steps: Optional[int]) -> None:
    if episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {episodes}")
    if max_steps is not None and max_steps < 1:
        raise ConfigError(f"--max-steps must be at least 1, got {max_steps}")


# ---------------------------------------------------------------------------- Q bias

@dataclass
class BiasStats:
    pairs: int
    mean_normalised_bias: Optional[float]
    std_normalised_bias: Optional[float]
    mean_q: Optional[float]
    mean_return_to_go: Optional[float]
    entropy_bonus: bool
    alpha: float
    gamma: float
    note: str = ""


def soft_returns_to_go(rewards: np.ndarray, log_probs: Optional[np.ndarray], gamma: float,
                       alpha: float) -> np.ndarray:
    """G_t = r_t + gamma (G_{t+1} - alpha log pi_{t+1}), G_{T-1} = r_{T-1}; no entropy term if log_probs is None."""
    rewards = np.asarray(rewards, dtype=np.float64)
    out = np.zeros_like(rewards)
    following = 0.0  # G_{t+1} - alpha log pi_{t+1}
    for t in range(len(rewards) - 1, -1, -1):
        out[t] = rewards[t] + gamma * following
        bonus = 0.0 if log_probs is None else alpha * float(log_probs[t])
        following = out[t] - bonus
    return out


def usable_steps(length: int, terminated: bool, gamma: float, tail: float = BIAS_TAIL) -> np.ndarray:
    """Boolean mask over t = 0..T-1 of the pairs the bias uses (see the module docstring)."""
    t = np.arange(length)
    if terminated:
        return np.ones(length, dtype=bool)
    return gamma ** (length - t).astype(np.float64) <= tail


def q_bias(episodes: list[Episode], q_fn: Callable[[np.ndarray, np.ndarray], np.ndarray], gamma: float,
           alpha: float, entropy_bonus: bool, tail: float = BIAS_TAIL) -> BiasStats:
    """Normalised Q bias over the usable (s_t, a_t) of recorded episodes; q_fn(obs[B, d], act[B, a]) -> Q[B]."""
    q_all, g_all = [], []
    for ep in episodes:
        mask = usable_steps(ep.length, ep.terminated, gamma, tail)
        if not mask.any():
            continue
        log_probs = np.asarray(ep.log_probs, dtype=np.float64) if entropy_bonus else None
        g_all.append(soft_returns_to_go(np.asarray(ep.rewards), log_probs, gamma, alpha)[mask])
        obs, act = np.asarray(ep.observations)[mask], np.asarray(ep.actions)[mask]
        q_all.append(np.asarray(q_fn(obs, act), dtype=np.float64).reshape(-1))
    stats = BiasStats(0, None, None, None, None, entropy_bonus, alpha, gamma)
    if not g_all:
        h = "never" if gamma >= 1 else f"{math.ceil(math.log(tail) / math.log(gamma))} steps"
        stats.note = (f"no (state, action) pair qualifies: no episode terminated and a truncated episode's "
                      f"step must be at least {h} before its cut-off (gamma^(T-t) <= {tail})")
        return stats
    q, g = np.concatenate(q_all), np.concatenate(g_all)
    stats.pairs, stats.mean_q, stats.mean_return_to_go = len(g), float(q.mean()), float(g.mean())
    if g.mean() == 0:
        stats.note = "the mean return-to-go is 0: the normalised bias is undefined"
        return stats
    normalised = (q - g) / abs(g.mean())
    stats.mean_normalised_bias, stats.std_normalised_bias = float(normalised.mean()), float(normalised.std())
    return stats


def ensemble_q(critics: CriticEnsemble, device: torch.device) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Mean over the N critics of Q_i(s, a), evaluated in batches."""
    def q_fn(obs: np.ndarray, act: np.ndarray) -> np.ndarray:
        values = []
        with torch.no_grad():
            for start in range(0, len(obs), 4096):
                o = torch.as_tensor(obs[start:start + 4096], dtype=torch.float32, device=device)
                a = torch.as_tensor(act[start:start + 4096], dtype=torch.float32, device=device)
                values.append(critics(o, a).mean(dim=0).cpu().numpy())
        return np.concatenate(values) if values else np.zeros(0)

    return q_fn


# ---------------------------------------------------------------------------- evaluation

@dataclass
class EvalReport:
    run: str
    checkpoint: str
    step: int
    episode: int
    env_id: str
    experiment_id: str
    seed: int
    stochastic: bool
    max_steps: Optional[int]
    returns: list[float]
    lengths: list[int]
    solve_threshold: Optional[float]
    seeds: list[int] = field(default_factory=list)
    bias: Optional[BiasStats] = None

    def summary(self) -> dict[str, Any]:
        r = np.asarray(self.returns, dtype=np.float64)
        solved = None if self.solve_threshold is None else float(np.mean(r >= self.solve_threshold))
        return {"episodes": len(r), "mean_return": float(r.mean()), "std_return": float(r.std()),
                "min_return": float(r.min()), "max_return": float(r.max()),
                "mean_length": float(np.mean(self.lengths)), "solved_share": solved}

    def to_json(self) -> dict[str, Any]:
        data = {k: v for k, v in asdict(self).items() if k != "bias"}
        data.update(self.summary())
        data["bias"] = None if self.bias is None else asdict(self.bias)
        return data


def evaluate_run(run_dir: Path, checkpoint: str = "latest", episodes: int = 20, seed: Optional[int] = None,
                 stochastic: bool = False, bias: bool = False, max_steps: Optional[int] = None) -> EvalReport:
    check_counts(episodes, max_steps)
    agent = load_agent(run_dir, checkpoint)
    env = make_env(agent.cfg.env_id, agent.cfg.env_kwargs)
    if max_steps is not None:
        from gymnasium.wrappers import TimeLimit

        env = TimeLimit(env, max_episode_steps=max_steps)
    seeds = episode_seeds(agent, seed, episodes)
    try:
        played = [play(env, agent, s, stochastic, record=bias) for s in seeds]
        threshold = reward_threshold(agent.cfg.env_id)
    finally:
        env.close()
    report = EvalReport(
        run=str(agent.run_dir), checkpoint=agent.checkpoint.name, step=agent.step, episode=agent.episode,
        env_id=agent.cfg.env_id, experiment_id=agent.cfg.experiment_id,
        seed=agent.cfg.seed if seed is None else seed, stochastic=stochastic, max_steps=max_steps,
        returns=[e.ret for e in played], lengths=[e.length for e in played],
        solve_threshold=None if threshold is None else float(threshold), seeds=seeds)
    if bias:
        report.bias = q_bias(played, ensemble_q(agent.critics, agent.device), agent.cfg.gamma, agent.alpha,
                             entropy_bonus=stochastic)
    return report


def append_result(run_dir: Path, record: dict[str, Any]) -> Path:
    """Add one line to runs/x/eval_results.jsonl (rewritten whole via a temporary file: never half a line)."""
    path = RunPaths(run_dir).eval_results
    old = path.read_bytes() if path.exists() else b""
    if old and not old.endswith(b"\n"):
        old += b"\n"
    try:
        write_atomic(path, old + (json.dumps(record) + "\n").encode())
    except OSError as exc:
        raise RunError(f"cannot write {path}: {exc}") from None
    return path


# ---------------------------------------------------------------------------- the command

def evaluate_command(run: Optional[Path], runs_dir: Path, checkpoint: str, episodes: int, seed: Optional[int],
                     stochastic: bool, bias: bool, max_steps: Optional[int], json_out: bool) -> dict[str, Any]:
    """`redq eval`: evaluate, append to eval_results.jsonl, print a table (or one JSON document)."""
    def note(text: str) -> None:
        print(text, file=sys.stderr if json_out else sys.stdout, flush=True)

    check_counts(episodes, max_steps)
    run_dir = choose_run(run, runs_dir, note)
    report = evaluate_run(run_dir, checkpoint, episodes, seed, stochastic, bias, max_steps)
    data = report.to_json()
    append_result(run_dir, {"evaluated_at": now_iso(), **data})
    if json_out:
        print(json.dumps(data))
    else:
        print_table(report)
        if report.bias is not None and report.bias.note:
            note(f"note: {report.bias.note}")
    return data


def print_table(report: EvalReport) -> None:
    from rich.console import Console
    from rich.table import Table

    s = report.summary()
    mode = "stochastic" if report.stochastic else "deterministic"
    table = Table(title=f"{report.experiment_id} on {report.env_id}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_row("checkpoint", f"{report.checkpoint} (step {report.step})")
    table.add_row("episodes", f"{s['episodes']} ({mode}, seed {report.seed})")
    table.add_row("return mean ± std", f"{s['mean_return']:.2f} ± {s['std_return']:.2f}")
    table.add_row("return min / max", f"{s['min_return']:.2f} / {s['max_return']:.2f}")
    table.add_row("mean length", f"{s['mean_length']:.1f}")
    if report.solve_threshold is None:
        table.add_row("solved", "- (env has no reward threshold)")
    else:
        table.add_row(f"solved (return ≥ {report.solve_threshold:g})", f"{100 * s['solved_share']:.0f}%")
    b = report.bias
    if b is not None:
        if b.mean_normalised_bias is None:
            table.add_row("normalised Q bias", "-")
        else:
            table.add_row("normalised Q bias mean ± std", f"{b.mean_normalised_bias:+.3f} ± {b.std_normalised_bias:.3f}")
            table.add_row("mean Q / mean return-to-go", f"{b.mean_q:.2f} / {b.mean_return_to_go:.2f}")
        table.add_row("bias pairs (entropy bonus)", f"{b.pairs} ({'yes' if b.entropy_bonus else 'no'})")
    Console().print(table)
