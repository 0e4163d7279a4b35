"""FB-CPR's regulariser: a discriminator between (state, z) pairs of the behaviour prior and of the policy, and a
critic of the discriminator's log-ratio reward that the actor maximises beside Q_FB (`--discriminator true`).

Prior pairs are motion states with the motion's own z (B averaged over the window ahead); policy pairs are
online states with the z they were collected under. The discriminator is trained as a binary classifier with a
WGAN gradient penalty on interpolates; its reward log(D / (1 - D)) is what the critic's TD learns, with
pessimism on the target as in the reference. Shapes: N batch, P ensemble members. Training-only: an exported
model has neither network.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from model.networks import embedding, trunk
from training.config import TrainConfig

REWARD_EPS = 1e-7  # D is clamped to [eps, 1 - eps] before the log-ratio: the reward stays within +-16


class Discriminator(nn.Module):
    """D(s, z) as a logit: normalised observation and z in, one number out."""

    def __init__(self, obs_dim: int, z_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        modules: list[nn.Module] = [nn.Linear(obs_dim + z_dim, hidden), nn.LayerNorm(hidden), nn.Tanh()]
        for _ in range(layers - 1):
            modules += [nn.Linear(hidden, hidden), nn.ReLU()]
        modules.append(nn.Linear(hidden, 1))
        self.net = nn.Sequential(*modules)

    def logits(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, z], dim=-1)).squeeze(-1)  # N

    def reward(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        d = torch.sigmoid(self.logits(obs, z)).clamp(REWARD_EPS, 1 - REWARD_EPS)
        return torch.log(d) - torch.log1p(-d)  # N


class Critic(nn.Module):
    """Q_disc(s, a, z): an ensemble shaped as F (an (s, z) and an (s, a) embedding, a trunk) with one output."""

    def __init__(self, obs_dim: int, action_dim: int, z_dim: int, hidden: int, layers: int, num_parallel: int):
        super().__init__()
        self.num_parallel = num_parallel
        self.embed_z = embedding(obs_dim + z_dim, hidden, 2, "simple", num_parallel)
        self.embed_sa = embedding(obs_dim + action_dim, hidden, 2, "simple", num_parallel)
        self.head = trunk(hidden, layers, 1, "simple", num_parallel)

    def forward(self, obs: torch.Tensor, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        p = self.num_parallel
        z_embedding = self.embed_z(torch.cat([obs, z], dim=-1).expand(p, -1, -1))
        sa_embedding = self.embed_sa(torch.cat([obs, action], dim=-1).expand(p, -1, -1))
        return self.head(torch.cat([sa_embedding, z_embedding], dim=-1)).squeeze(-1)  # P x N


class DiscriminatorPrior:
    """The discriminator, the critic and its Polyak target, with their optimisers and updates."""

    def __init__(self, cfg: TrainConfig, obs_dim: int, action_dim: int, device: torch.device) -> None:
        self.cfg = cfg
        self.discriminator = Discriminator(obs_dim, cfg.z_dim, cfg.disc_hidden_dim, cfg.disc_hidden_layers).to(device)
        self.critic = Critic(obs_dim, action_dim, cfg.z_dim, cfg.hidden_dim, cfg.hidden_layers, cfg.num_parallel).to(
            device
        )
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.disc_optimizer = torch.optim.Adam(self.discriminator.parameters(), lr=cfg.lr_discriminator)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic)

    def gradient_penalty(self, prior_obs, prior_z, policy_obs, policy_z) -> torch.Tensor:
        """(|grad D| - 1)^2 at random interpolates of prior and policy pairs (WGAN-GP)."""
        alpha = torch.rand(len(prior_obs), 1, device=prior_obs.device)
        obs = (alpha * prior_obs + (1 - alpha) * policy_obs).requires_grad_(True)
        z = (alpha * prior_z + (1 - alpha) * policy_z).requires_grad_(True)
        logits = self.discriminator.logits(obs, z)
        grad_obs, grad_z = torch.autograd.grad(logits.sum(), (obs, z), create_graph=True)
        return ((torch.cat([grad_obs, grad_z], dim=-1).norm(dim=-1) - 1) ** 2).mean()

    def update_discriminator(self, prior_obs, prior_z, policy_obs, policy_z) -> dict[str, float]:
        prior_loss = -F.logsigmoid(self.discriminator.logits(prior_obs, prior_z)).mean()
        policy_loss = F.softplus(self.discriminator.logits(policy_obs, policy_z)).mean()  # -log(1 - D)
        loss = prior_loss + policy_loss
        penalty = torch.zeros((), device=prior_obs.device)
        if self.cfg.disc_grad_penalty > 0:
            penalty = self.gradient_penalty(prior_obs, prior_z, policy_obs, policy_z)
            loss = loss + self.cfg.disc_grad_penalty * penalty
        self.disc_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.disc_optimizer.step()
        return {"disc_prior_loss": prior_loss.item(), "disc_policy_loss": policy_loss.item(), "disc_gp": penalty.item()}

    def update_critic(self, obs, action, next_obs, z, next_action, pessimistic) -> dict[str, float]:
        """TD on Q_disc with the discriminator's reward of s; `pessimistic(P x N, k) -> N` as the FB agent's."""
        with torch.no_grad():
            reward = self.discriminator.reward(obs, z)  # N
            next_v = pessimistic(self.target_critic(next_obs, z, next_action), self.cfg.critic_pessimism)
            target = reward + self.cfg.discount * next_v  # N
        q = self.critic(obs, z, action)  # P x N
        loss = 0.5 * q.shape[0] * F.mse_loss(q, target.expand_as(q))
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_optimizer.step()
        return {"critic_loss": loss.item(), "disc_reward": reward.mean().item(), "critic_q": q.mean().item()}

    @torch.no_grad()
    def update_target(self) -> None:
        for p, tp in zip(self.critic.parameters(), self.target_critic.parameters(), strict=True):
            tp.lerp_(p, self.cfg.critic_tau)

    def state_dict(self) -> dict:
        return {
            "discriminator": self.discriminator.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "disc_optimizer": self.disc_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.discriminator.load_state_dict(state["discriminator"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        self.disc_optimizer.load_state_dict(state["disc_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
