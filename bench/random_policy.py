"""Mean return of a uniform random policy per env: the lower end of the normalised score in
`redq plot`.

    python bench/random_policy.py                       # lunar and bipedal, 1000 episodes each
    python bench/random_policy.py --env lunar --episodes 500

Episode i resets with seed i and draws its actions uniformly from the env's
action box with `action_space.sample()` seeded by i, so the numbers are
reproducible. The results are recorded in redq_cli/algo/envs.py
(RANDOM_POLICY_RETURNS) and docs/sweeps-and-plots.md.
"""

from __future__ import annotations

import json

import common  # noqa: F401  (first: puts this checkout's redq_cli on sys.path)
import numpy as np
from common import make_parser

from redq_cli.algo.envs import make_env, resolve_env


def random_returns(env_name: str, episodes: int) -> list[float]:
    spec = resolve_env(env_name)
    env = make_env(spec.env_id, spec.kwargs)
    returns = []
    for i in range(episodes):
        env.reset(seed=i)
        env.action_space.seed(i)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


def main() -> None:
    parser = make_parser(__doc__)
    parser.add_argument(
        "--env", action="append", help="env alias or id (repeatable) [default: lunar, bipedal]"
    )
    parser.add_argument(
        "--episodes", type=int, default=1000, help="episodes per env [default: 1000]"
    )
    args = parser.parse_args()
    out = {}
    for name in args.env or ["lunar", "bipedal"]:
        returns = np.array(random_returns(name, args.episodes))
        out[resolve_env(name).env_id] = {
            "episodes": len(returns),
            "mean": round(float(returns.mean()), 2),
            "std": round(float(returns.std(ddof=1)), 2),
            "sem": round(float(returns.std(ddof=1) / np.sqrt(len(returns))), 2),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
