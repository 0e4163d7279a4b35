"""The networks of a forward-backward model, laid out so that public Meta Motivo state dicts load unchanged.

Module names and sequential indices are part of the checkpoint format: `_backward_map.net.0.weight`,
`_forward_map.embed_sa.1.mlp.0.weight`, ... Change them and public checkpoints stop loading.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from model.config import ActorConfig, BackwardConfig, ForwardConfig, ModelConfig


class EnsembleLinear(nn.Module):
    """P independent linear layers applied to a (P, N, in) batch: weights (P, in, out), biases (P, 1, out)."""

    def __init__(self, in_dim: int, out_dim: int, num_parallel: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_parallel, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(num_parallel, 1, out_dim))
        bound = 1.0 / math.sqrt(in_dim)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)  # P x N x out


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last dim with one affine pair per ensemble member: weight and bias (P, 1, d)."""

    def __init__(self, dim: int, num_parallel: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(num_parallel, 1, dim))
        self.bias = nn.Parameter(torch.zeros(num_parallel, 1, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.layer_norm(x, x.shape[-1:], eps=1e-5) * self.weight + self.bias


def _linear(in_dim: int, out_dim: int, num_parallel: int) -> nn.Module:
    return nn.Linear(in_dim, out_dim) if num_parallel == 1 else EnsembleLinear(in_dim, out_dim, num_parallel)


def _layer_norm(dim: int, num_parallel: int) -> nn.Module:
    return nn.LayerNorm(dim) if num_parallel == 1 else EnsembleLayerNorm(dim, num_parallel)


class ResidualBlock(nn.Module):
    """`activation(Linear(LayerNorm(x)))`, plus x where `residual`; keys `mlp.0` (norm) and `mlp.1` (linear)."""

    def __init__(self, in_dim: int, out_dim: int, num_parallel: int, activation: bool, residual: bool) -> None:
        super().__init__()
        self.mlp = nn.Sequential(_layer_norm(in_dim, num_parallel), _linear(in_dim, out_dim, num_parallel))
        self.activation = activation
        self.residual = residual

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.mlp(x)
        if self.activation:
            y = F.mish(y)
        return x + y if self.residual else y


def embedding(in_dim: int, hidden: int, layers: int, model: str, num_parallel: int = 1) -> nn.Sequential:
    """An input embedding from `in_dim` to `hidden / 2` features."""
    if model == "simple":
        modules = [_linear(in_dim, hidden, num_parallel), _layer_norm(hidden, num_parallel), nn.Tanh()]
        for _ in range(layers - 2):
            modules += [_linear(hidden, hidden, num_parallel), nn.ReLU()]
        modules += [_linear(hidden, hidden // 2, num_parallel), nn.ReLU()]
        return nn.Sequential(*modules)
    blocks = [ResidualBlock(in_dim, hidden, num_parallel, activation=True, residual=False)]
    blocks += [ResidualBlock(hidden, hidden, num_parallel, True, True) for _ in range(layers - 2)]
    blocks += [ResidualBlock(hidden, hidden // 2, num_parallel, activation=True, residual=False)]
    return nn.Sequential(*blocks)


def trunk(hidden: int, layers: int, out_dim: int, model: str, num_parallel: int = 1) -> nn.Sequential:
    """The head after the concatenated embeddings (hidden features in), with no output activation."""
    if model == "simple":
        modules: list[nn.Module] = []
        for _ in range(layers):
            modules += [_linear(hidden, hidden, num_parallel), nn.ReLU()]
        modules.append(_linear(hidden, out_dim, num_parallel))
        return nn.Sequential(*modules)
    blocks = [ResidualBlock(hidden, hidden, num_parallel, True, True) for _ in range(layers)]
    blocks.append(ResidualBlock(hidden, out_dim, num_parallel, activation=False, residual=False))
    return nn.Sequential(*blocks)


def project(z: torch.Tensor) -> torch.Tensor:
    """sqrt(d) * z / ||z|| per row (differentiable): the sphere that task latents and normalised B live on."""
    return math.sqrt(z.shape[-1]) * F.normalize(z, dim=-1)


class BackwardMap(nn.Module):
    """B(s): normalised observation -> z_dim embedding, rescaled to norm sqrt(z_dim) where `norm`."""

    def __init__(self, obs_dim: int, z_dim: int, cfg: BackwardConfig) -> None:
        super().__init__()
        h = cfg.hidden_dim
        modules: list[nn.Module] = [nn.Linear(obs_dim, h), nn.LayerNorm(h), nn.Tanh()]
        for _ in range(cfg.hidden_layers - 1):
            modules += [nn.Linear(h, h), nn.ReLU()]
        modules.append(nn.Linear(h, z_dim))
        self.net = nn.Sequential(*modules)
        self.norm = cfg.norm

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        b = self.net(obs)  # N x z_dim
        return project(b) if self.norm else b


class ForwardMap(nn.Module):
    """F(s, a, z): an ensemble of `num_parallel` successor-feature heads, (P, N, z_dim)."""

    def __init__(self, obs_dim: int, action_dim: int, z_dim: int, cfg: ForwardConfig) -> None:
        super().__init__()
        h, p = cfg.hidden_dim, cfg.num_parallel
        self.num_parallel = p
        self.embed_z = embedding(obs_dim + z_dim, h, cfg.embedding_layers, cfg.model, p)
        self.embed_sa = embedding(obs_dim + action_dim, h, cfg.embedding_layers, cfg.model, p)
        self.Fs = trunk(h, cfg.hidden_layers, z_dim, cfg.model, p)

    def forward(self, obs: torch.Tensor, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        p = self.num_parallel
        z_embedding = self.embed_z(torch.cat([obs, z], dim=-1).expand(p, -1, -1))  # P x N x h/2
        sa_embedding = self.embed_sa(torch.cat([obs, action], dim=-1).expand(p, -1, -1))  # P x N x h/2
        return self.Fs(torch.cat([sa_embedding, z_embedding], dim=-1))  # P x N x z_dim


class Actor(nn.Module):
    """pi(s, z): the deterministic action tanh(trunk(...)); exploration adds constant-std Gaussian noise."""

    def __init__(self, obs_dim: int, action_dim: int, z_dim: int, cfg: ActorConfig) -> None:
        super().__init__()
        h = cfg.hidden_dim
        self.embed_z = embedding(obs_dim + z_dim, h, cfg.embedding_layers, cfg.model)
        self.embed_s = embedding(obs_dim, h, cfg.embedding_layers, cfg.model)
        self.policy = trunk(h, cfg.hidden_layers, action_dim, cfg.model)

    def forward(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        z_embedding = self.embed_z(torch.cat([obs, z], dim=-1))  # N x h/2
        s_embedding = self.embed_s(obs)  # N x h/2
        return torch.tanh(self.policy(torch.cat([s_embedding, z_embedding], dim=-1)))  # N x action_dim


def observation_normalizer(config: ModelConfig) -> nn.Module:
    """Batch-norm running statistics (no affine), used in eval mode as (x - mean) / sqrt(var + 1e-5)."""
    if not config.norm_obs:
        return nn.Identity()
    return nn.BatchNorm1d(config.obs_dim, affine=False, momentum=0.01, eps=1e-5)


class FBNetworks(nn.Module):
    """The four parts a frozen model needs; attribute names are the public checkpoint's key prefixes."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        a = config.archi
        self._backward_map = BackwardMap(config.obs_dim, a.z_dim, a.b)
        self._forward_map = ForwardMap(config.obs_dim, config.action_dim, a.z_dim, a.f)
        self._actor = Actor(config.obs_dim, config.action_dim, a.z_dim, a.actor)
        self._obs_normalizer = observation_normalizer(config)
