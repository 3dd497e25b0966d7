"""The REDQ update written the plain, per-critic way: the test oracle, and the speed baseline of
bench/.

tests/test_speed_paths.py checks that `Agent.update` computes what this does;
bench/compare.py and bench/floor.py time it beside the agent.

This is how the update is usually written (and roughly how the official REDQ
code is organised): one `nn.Sequential` and one Adam per critic, Python loops
over the critics, a per-parameter polyak loop, `torch.distributions.Normal` for
the policy, and a `.item()` read-out of the losses after every update. It
computes the same mathematics as `redq_cli.algo.agent.Agent` (same target over M of
N, same losses, same default hyperparameters) so that timing the two side by
side compares implementations, not algorithms. It is not used by the CLI.

Interface (what the bench loop needs): `act(obs) -> np.ndarray` and
`update(batches)`, where `batches` are `redq_cli.algo.agent.Batch` minibatches.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Normal


def plain_mlp(sizes, final_relu: bool = False) -> nn.Sequential:
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or final_relu:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class PlainPolicy(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden) -> None:
        super().__init__()
        self.trunk = plain_mlp([obs_dim, *hidden], final_relu=True)
        self.mean_head = nn.Linear(hidden[-1], act_dim)
        self.log_std_head = nn.Linear(hidden[-1], act_dim)

    def forward(self, obs: torch.Tensor, deterministic: bool = False):
        h = self.trunk(obs)
        mean = self.mean_head(h)
        log_std = torch.clamp(self.log_std_head(h), -20, 2)
        dist = Normal(mean, log_std.exp())
        u = mean if deterministic else dist.rsample()
        log_prob = dist.log_prob(u).sum(dim=-1)
        log_prob = log_prob - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(dim=-1)
        return torch.tanh(u), log_prob


class ReferenceREDQ:
    """N separate critics, N separate Adams, Python loops everywhere."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        n_critics: int = 10,
        m_subset: int = 2,
        hidden=(256, 256),
        lr: float = 3e-4,
        gamma: float = 0.99,
        tau: float = 0.005,
        alpha=None,
        seed: int = 0,
        device: str = "cpu",
    ) -> None:
        self.n, self.m, self.gamma, self.polyak = n_critics, m_subset, gamma, 1.0 - tau
        self.device = torch.device(device)
        self.index_rng = np.random.default_rng(seed)
        self.policy = PlainPolicy(obs_dim, act_dim, hidden).to(self.device)
        self.policy_opt = torch.optim.Adam(self.policy.parameters(), lr=lr)
        self.critics, self.targets, self.critic_opts = [], [], []
        for _ in range(n_critics):
            critic = plain_mlp([obs_dim + act_dim, *hidden, 1]).to(self.device)
            target = plain_mlp([obs_dim + act_dim, *hidden, 1]).to(self.device)
            target.load_state_dict(critic.state_dict())
            self.critics.append(critic)
            self.targets.append(target)
            self.critic_opts.append(torch.optim.Adam(critic.parameters(), lr=lr))
        self.auto_alpha = alpha is None
        self.log_alpha = torch.zeros(1, requires_grad=True, device=self.device)
        self.alpha = 1.0 if alpha is None else float(alpha)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=lr)
        self.target_entropy = -float(act_dim)
        self.last_logs: dict[str, float] = {}

    def act(self, obs) -> np.ndarray:
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            action, _ = self.policy(obs_t)
        return action.cpu().numpy()[0]

    def update(self, batches) -> None:
        for g, batch in enumerate(batches):
            obs, act, rew, next_obs, done = (
                batch.obs,
                batch.act,
                batch.rew,
                batch.next_obs,
                batch.terminated,
            )
            rew, done = rew.unsqueeze(1), done.unsqueeze(1)
            # target over a random subset of M of the N target critics
            chosen = self.index_rng.choice(self.n, self.m, replace=False)
            with torch.no_grad():
                next_action, next_log_prob = self.policy(next_obs)
                next_q_list = []
                for i in chosen:
                    next_q_list.append(self.targets[i](torch.cat([next_obs, next_action], 1)))
                next_q = torch.cat(next_q_list, 1).min(dim=1, keepdim=True)[0]
                y = rew + self.gamma * (1 - done) * (
                    next_q - self.alpha * next_log_prob.unsqueeze(1)
                )
            q_list = []
            for i in range(self.n):
                q_list.append(self.critics[i](torch.cat([obs, act], 1)))
            q_all = torch.cat(q_list, 1)
            critic_loss = F.mse_loss(q_all, y.expand(-1, self.n)) * self.n
            for opt in self.critic_opts:
                opt.zero_grad()
            critic_loss.backward()
            for opt in self.critic_opts:
                opt.step()
            with torch.no_grad():
                for i in range(self.n):
                    for p_targ, p in zip(
                        self.targets[i].parameters(), self.critics[i].parameters()
                    ):
                        p_targ.data.mul_(self.polyak)
                        p_targ.data.add_((1 - self.polyak) * p.data)
            self.last_logs["critic_loss"] = critic_loss.item()

            if g == len(batches) - 1:  # policy and alpha once per environment step
                for critic in self.critics:
                    critic.requires_grad_(False)
                action, log_prob = self.policy(obs)
                q_pi = torch.cat(
                    [critic(torch.cat([obs, action], 1)) for critic in self.critics], 1
                )
                policy_loss = (self.alpha * log_prob - q_pi.mean(dim=1)).mean()
                self.policy_opt.zero_grad()
                policy_loss.backward()
                self.policy_opt.step()
                for critic in self.critics:
                    critic.requires_grad_(True)
                if self.auto_alpha:
                    alpha_loss = -(
                        self.log_alpha * (log_prob.detach() + self.target_entropy)
                    ).mean()
                    self.alpha_opt.zero_grad()
                    alpha_loss.backward()
                    self.alpha_opt.step()
                    self.alpha = self.log_alpha.exp().item()
                self.last_logs["policy_loss"] = policy_loss.item()
