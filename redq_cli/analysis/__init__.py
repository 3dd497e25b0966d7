"""Reading finished or running runs: evaluation and Q-bias, rollouts, render, videos, curves, plots,
listing."""
