"""The batched critic ensemble and the tanh-Gaussian policy: the reference implementation, plain
autograd. `CriticEnsemble` stacks the N independent critics as [N, in, out] tensors (one `baddbmm`
per layer; `members=` evaluates a subset). Under bf16 the output layers stay fp32
(docs/performance.md, bf16). Every product goes through the network's `products`, the hook of
`--kernels fastest-matmul`; the fused critics subclass `CriticEnsemble`, nothing here branches on
it.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from redq_cli.algo.batch_renorm import BatchRenorm, RenormSettings

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class TorchProducts:
    """The networks' matrix products as torch's own ops (MKL on a CPU). A network's `products` is
    this unless an implementation gives it an object with the same two functions computing the same
    products on another path (kernels/matmul_path.py)."""

    linear = staticmethod(F.linear)  # (x, weight, bias): x @ weight^T + bias
    batched = staticmethod(torch.baddbmm)  # (bias, x, w): bias + x @ w, per stacked critic


TORCH_PRODUCTS = TorchProducts()


class Linear(nn.Linear):
    """nn.Linear whose product is `products.linear` (by default F.linear, as nn.Linear's own)."""

    products = TORCH_PRODUCTS

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.products.linear(x, self.weight, self.bias)


class CriticEnsemble(nn.Module):
    """N independent Q(s, a) MLPs evaluated with batched matrix products."""

    products = TORCH_PRODUCTS

    def __init__(
        self,
        n_critics: int,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        dropout: float = 0.0,
        layer_norm: bool = False,
        renorm: Optional[RenormSettings] = None,
    ) -> None:
        super().__init__()
        self.n_critics = n_critics
        self.dropout = dropout
        sizes = [obs_dim + act_dim, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            # nn.Linear's default init (kaiming_uniform with a=sqrt(5) == U(-1/sqrt(fan_in),
            # 1/sqrt(fan_in)))
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(
                nn.Parameter(torch.empty(n_critics, fan_in, fan_out).uniform_(-bound, bound))
            )
            self.biases.append(
                nn.Parameter(torch.empty(n_critics, 1, fan_out).uniform_(-bound, bound))
            )
        # DroQ's LayerNorm: one affine pair per critic and hidden layer.
        self.norm_weights = nn.ParameterList()
        self.norm_biases = nn.ParameterList()
        if layer_norm:
            for width in hidden:
                self.norm_weights.append(nn.Parameter(torch.ones(n_critics, 1, width)))
                self.norm_biases.append(nn.Parameter(torch.zeros(n_critics, 1, width)))
        # CrossQ's Batch Renormalization: on the input and after every hidden ReLU, statistics per
        # critic.
        self.renorms = nn.ModuleList()
        if renorm is not None:
            self.renorms.extend(BatchRenorm(width, (n_critics,), renorm) for width in sizes[:-1])

    @property
    def layer_norm(self) -> bool:
        return len(self.norm_weights) > 0

    def forward(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        members: Optional[torch.Tensor] = None,
        detach_params: bool = False,
    ) -> torch.Tensor:
        """Q values, shape [K, B] with K = N (all critics) or len(members).

        obs/act are [B, dim] (the same batch for every critic) or [K, B, dim].
        `detach_params=True` lets gradients reach the inputs only (the policy
        objective) without toggling requires_grad on the parameters, which
        would also make torch.compile recompile.
        """
        x = self.joint_input(obs, act, members)
        *hidden_layers, output_layer = range(len(self.weights))
        if self.batch_renorm:
            x = self.renorms[0](x, detach_params)
        for layer in hidden_layers:
            w, b = self.pick(self.weights[layer], self.biases[layer], members, detach_params)
            x = self.products.batched(b, x, w)
            if self.dropout > 0:
                x = self.drop(x)
            if self.layer_norm:
                g, beta = self.pick(
                    self.norm_weights[layer], self.norm_biases[layer], members, detach_params
                )
                x = F.layer_norm(x, x.shape[-1:]) * g + beta
            x = torch.relu_(
                x
            )  # in place: x is a fresh intermediate; saves one [K, B, width] buffer
            if self.batch_renorm:
                x = self.renorms[layer + 1](x, detach_params)
        w, b = self.pick(
            self.weights[output_layer], self.biases[output_layer], members, detach_params
        )
        with full_precision(x):
            q = self.products.batched(b, x.float(), w)
        return q.squeeze(-1)

    def drop(self, x: torch.Tensor) -> torch.Tensor:
        """DroQ's dropout of one hidden layer's pre-activations (kernels/sparse_dropout.py draws it
        otherwise)."""
        return F.dropout(x, p=self.dropout, training=self.training)

    def joint_input(
        self, obs: torch.Tensor, act: torch.Tensor, members: Optional[torch.Tensor]
    ) -> torch.Tensor:
        """[s; a] for each evaluated critic: [K, B, obs + act] (a broadcast view when obs/act are
        [B, dim])."""
        x = torch.cat([obs, act], dim=-1)
        k = self.n_critics if members is None else members.shape[0]
        if self.batch_renorm and members is not None:
            raise ValueError(
                "batch-renormalized critics keep statistics per critic: evaluate all of them"
            )
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(k, *x.shape)
        return x

    @property
    def batch_renorm(self) -> bool:
        return len(self.renorms) > 0

    @staticmethod
    def pick(
        first: torch.Tensor, second: torch.Tensor, members: Optional[torch.Tensor], detach: bool
    ):
        """A layer's two stacked tensors for the critics in `members` (all when None), detached if
        asked."""
        if (
            members is not None
        ):  # index_select copies whole rows, faster than first[members] (docs/performance.md)
            first, second = first.index_select(0, members), second.index_select(0, members)
        if detach:
            first, second = first.detach(), second.detach()
        return first, second


def full_precision(x: torch.Tensor):
    """Leave autocast for a cheap, precision-critical layer (a no-op without autocast)."""
    return torch.autocast(device_type=x.device.type, enabled=False)


def mlp(sizes: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(Linear(fan_in, fan_out))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class SquashedSample(NamedTuple):
    """a = tanh(u), u = mean + std * noise, and log pi(a)."""

    action: torch.Tensor
    log_prob: torch.Tensor


def standard_noise(mean: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """noise ~ N(0, I) shaped like `mean`: from torch's global generator, or from `generator` (the
    seeded stochastic episodes of `redq eval`/`render`).

    The one place the policy's action noise is drawn (`TanhGaussianPolicy.sample`, the agent's
    acting and next actions, the written-out policy gradient): every implementation consumes the
    same random stream.
    """
    if generator is None:
        return torch.randn_like(mean)
    return torch.randn(
        mean.shape, generator=generator, device=generator.device, dtype=mean.dtype
    ).to(mean.device)


def squash(mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor) -> SquashedSample:
    """The reparameterised draw of pi(.|s) for given standard noise: a = tanh(mean + std * noise),
    log pi(a)."""
    pre_tanh = mean + log_std.exp() * noise
    return SquashedSample(torch.tanh(pre_tanh), squashed_gaussian_log_prob(mean, log_std, pre_tanh))


def sample_squashed_gaussian(
    mean: torch.Tensor, log_std: torch.Tensor, generator: Optional[torch.Generator] = None
) -> SquashedSample:
    """A reparameterised draw of pi(.|s) from its mean and log std (noise from `standard_noise`)."""
    return squash(mean, log_std, standard_noise(mean, generator))


def squashed_gaussian_log_prob(
    mean: torch.Tensor, log_std: torch.Tensor, pre_tanh: torch.Tensor
) -> torch.Tensor:
    """log pi(tanh(u)) for u ~ N(mean, std), summed over action dims.

    The change of variables subtracts log(1 - tanh(u)^2), written in the
    numerically stable form 2 (log 2 - u - softplus(-2u)).
    """
    gaussian = (
        -0.5 * ((pre_tanh - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    ).sum(-1)
    log_det = (2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))).sum(-1)
    return gaussian - log_det


class TanhGaussianPolicy(nn.Module):
    """pi(a|s): a = tanh(u), u ~ N(mu(s), sigma(s)), actions in [-1, 1]."""

    products = TORCH_PRODUCTS  # the heads' product; the trunk's Linear layers have their own

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        renorm: Optional[RenormSettings] = None,
    ) -> None:
        super().__init__()
        if renorm is None:
            self.trunk = mlp([obs_dim, *hidden])
            self.trunk.append(nn.ReLU())
        else:  # CrossQ: Batch Renormalization on the input and after every hidden ReLU
            self.trunk = nn.Sequential(BatchRenorm(obs_dim, settings=renorm))
            for fan_in, fan_out in zip([obs_dim, *hidden[:-1]], hidden):
                self.trunk.extend(
                    [Linear(fan_in, fan_out), nn.ReLU(), BatchRenorm(fan_out, settings=renorm)]
                )
        self.mean = Linear(hidden[-1], act_dim)
        self.log_std = Linear(hidden[-1], act_dim)

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """mean and log std (clamped) of the Gaussian before the tanh."""
        return self.heads(self.trunk(obs))

    def heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """mean and clamped log std from the trunk's output h, in fp32 (they give the
        log-probabilities)."""
        with full_precision(h):
            mean, log_std = self.products.linear(h.float(), *self.joint_heads()).chunk(2, dim=-1)
            return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def joint_heads(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Both heads as one [2A, hidden] layer (weight, bias): one pass over h instead of two."""
        return (
            torch.cat([self.mean.weight, self.log_std.weight]),
            torch.cat([self.mean.bias, self.log_std.bias]),
        )

    def sample(
        self, obs: torch.Tensor, generator: Optional[torch.Generator] = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action and its log-probability; noise from `generator` if given, else the
        global stream."""
        draw = sample_squashed_gaussian(*self.distribution(obs), generator=generator)
        return draw.action, draw.log_prob

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        mean, _ = self.distribution(obs)
        return torch.tanh(mean)
