"""Forward-backward updates: the FB Bellman loss, B's orthonormality, the actor, and the motion prior.

Shapes: N batch, P ensemble members, d z_dim. Targets are Polyak copies of F and B; they live here only
(the frozen inference model in `model` has none). Rewards are never used.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from model import BFM, FBNetworks, ModelConfig
from model.config import ActorConfig, ArchiConfig, BackwardConfig, ForwardConfig
from model.networks import project
from training.config import TrainConfig
from training.discriminator import DiscriminatorPrior


def pessimistic(preds: torch.Tensor, penalty: float) -> torch.Tensor:
    """mean - penalty * (mean absolute difference between ensemble members) over dim 0 (P x ...).

    With two members this is mean - penalty * |Q1 - Q2|, the reference FB-CPR's uncertainty (not the std).
    """
    p = preds.shape[0]
    if p == 1:
        return preds[0]
    spread = (preds[:, None] - preds[None, :]).abs().sum((0, 1)) / (p * p - p)
    return preds.mean(0) - penalty * spread


def straight_through_clamp(x: torch.Tensor, low: float = -1.0, high: float = 1.0) -> torch.Tensor:
    """The clamped value forward, the identity's gradient backward: a saturated action still learns."""
    return x + (x.clamp(low, high) - x).detach()


def f_norm_bound(cfg: TrainConfig) -> float:
    """The largest reachable |F|: sum_t gamma^t |B(s_t)| with |B| = sqrt(d), so |F.z| <= d / (1 - gamma)."""
    return cfg.z_dim**0.5 / (1.0 - cfg.discount)


def bound_norm(f: torch.Tensor, bound: float) -> tuple[torch.Tensor, torch.Tensor]:
    """f rescaled along its last dim to norm at most `bound`, and the mask of the rows that were rescaled."""
    norm = f.norm(dim=-1, keepdim=True)
    over = norm > bound
    return torch.where(over, f * (bound / norm.clamp(min=1e-12)), f), over.squeeze(-1)


def model_config(cfg: TrainConfig, obs_dim: int, action_dim: int) -> ModelConfig:
    return ModelConfig(
        obs_dim=obs_dim,
        action_dim=action_dim,
        seq_length=cfg.seq_length,
        actor_std=cfg.actor_std,
        archi=ArchiConfig(
            z_dim=cfg.z_dim,
            f=ForwardConfig(hidden_dim=cfg.hidden_dim, hidden_layers=cfg.hidden_layers, num_parallel=cfg.num_parallel),
            b=BackwardConfig(hidden_dim=cfg.b_hidden_dim, hidden_layers=cfg.b_hidden_layers),
            actor=ActorConfig(hidden_dim=cfg.hidden_dim, hidden_layers=cfg.hidden_layers),
        ),
    )


@dataclass
class MotionSet:
    """Transitions of scripted motions, with each one's window of next observations for its z."""

    obs: torch.Tensor  # M x obs_dim
    action: torch.Tensor  # M x action_dim
    next_obs: torch.Tensor  # M x obs_dim
    window: torch.Tensor  # M x seq_length: indices into next_obs, within the same motion
    window_mask: torch.Tensor  # M x seq_length: 1 where the window has not run past the motion's end

    @classmethod
    def from_episodes(cls, episodes: list[dict[str, np.ndarray]], seq_length: int) -> MotionSet:
        obs, action, next_obs, window, mask = [], [], [], [], []
        offset = 0
        for episode in episodes:
            t = len(episode["action"])
            obs.append(episode["obs"][:-1])
            next_obs.append(episode["obs"][1:])
            action.append(episode["action"])
            ends = np.arange(t)[:, None] + np.arange(seq_length)[None, :]  # t x seq
            mask.append(ends < t)
            window.append(offset + np.minimum(ends, t - 1))
            offset += t

        def cat(parts, dtype=torch.float32):
            return torch.as_tensor(np.concatenate(parts), dtype=dtype)

        return cls(cat(obs), cat(action), cat(next_obs), cat(window, torch.long), cat(mask))

    def __len__(self) -> int:
        return len(self.obs)

    def to(self, device: torch.device | str) -> MotionSet:
        """A copy on `device` (the trainer's networks read it every update)."""
        return MotionSet(*(getattr(self, f.name).to(device) for f in dataclasses.fields(self)))


class FBAgent:
    """The networks being trained, their targets and optimisers, and one `update` per batch."""

    def __init__(self, cfg: TrainConfig, obs_dim: int, action_dim: int) -> None:
        self.cfg = cfg
        self.model_config = model_config(cfg, obs_dim, action_dim)
        self.device = torch.device(cfg.device)
        self.networks = FBNetworks(self.model_config).to(self.device)
        self.target_backward = copy.deepcopy(self.networks._backward_map).requires_grad_(False)
        self.target_forward = copy.deepcopy(self.networks._forward_map).requires_grad_(False)
        self.fb_optimizer = torch.optim.Adam(
            [
                {"params": self.networks._forward_map.parameters(), "lr": cfg.lr_f},
                {"params": self.networks._backward_map.parameters(), "lr": cfg.lr_b},
            ]
        )
        self.actor_optimizer = torch.optim.Adam(self.networks._actor.parameters(), lr=cfg.lr_actor)
        self.prior = DiscriminatorPrior(cfg, obs_dim, action_dim, self.device) if cfg.discriminator else None
        self.updates = 0

    # -- pieces -----------------------------------------------------------------------------------------------

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.networks._obs_normalizer.eval()(obs)

    def update_normalizer(self, *batches: torch.Tensor) -> None:
        """One running-statistics step over every batch given (the states of obs and of next_obs alike)."""
        with torch.no_grad():
            self.networks._obs_normalizer.train()(torch.cat(batches))

    def noisy_action(self, obs_n: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """pi(s, z) plus clipped Gaussian noise, the same noise the collector explores with, kept in [-1, 1]."""
        action = self.networks._actor(obs_n, z)
        noise = (self.cfg.actor_std * torch.randn_like(action)).clamp(-self.cfg.noise_clip, self.cfg.noise_clip)
        return straight_through_clamp(action + noise)

    def motion_z(self, motions: MotionSet, index: torch.Tensor) -> torch.Tensor:
        """z of motion transitions: project(mean of B over the window of next observations ahead)."""
        window, mask = motions.window[index], motions.window_mask[index]  # n x seq
        b = self.networks._backward_map(self.normalize(motions.next_obs[window.flatten()])).view(
            *window.shape, -1
        )  # n x seq x d
        return project((b * mask[..., None]).sum(1) / mask.sum(1, keepdim=True))  # n x d

    @torch.no_grad()
    def sample_z(
        self, n: int, goal_obs: torch.Tensor, motions: MotionSet | None, rng: np.random.Generator
    ) -> torch.Tensor:
        """The training mix: B of buffer states, motion-window z, and uniform directions on the sphere."""
        cfg = self.cfg
        z = project(torch.randn(n, cfg.z_dim, device=self.device))  # n x d
        kind = rng.random(n)
        goal = torch.from_numpy(kind < cfg.goal_z_ratio).to(self.device)
        if goal.any():
            z[goal] = project(self.networks._backward_map(self.normalize(goal_obs.to(self.device)[goal])))
        motion = torch.from_numpy((kind >= cfg.goal_z_ratio) & (kind < cfg.goal_z_ratio + cfg.motion_z_ratio))
        if motions is not None and motion.any():
            index = torch.from_numpy(rng.integers(0, len(motions), size=int(motion.sum()))).to(self.device)
            z[motion.to(self.device)] = self.motion_z(motions, index)
        return z

    # -- the update ---------------------------------------------------------------------------------------------

    def update(
        self,
        batch: dict[str, torch.Tensor],
        motions: MotionSet | None,
        rng: np.random.Generator,
        policy_pairs: dict[str, torch.Tensor] | None = None,
    ) -> dict[str, float]:
        """One update of every part; `policy_pairs` (online obs and the z they were collected under) feed the
        discriminator, where there is one."""
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        if not self.cfg.freeze_normalizer:
            self.update_normalizer(batch["obs"], batch["next_obs"])
        obs_n = self.normalize(batch["obs"])  # N x obs
        next_obs_n = self.normalize(batch["next_obs"])  # N x obs
        action = batch["action"]  # N x a
        z = self.sample_z(len(obs_n), batch["next_obs"].roll(1, 0), motions, rng)  # N x d
        metrics = self._update_fb(obs_n, action, next_obs_n, z)
        if self.prior is not None:
            metrics |= self._update_prior(obs_n, action, next_obs_n, z, motions, policy_pairs, rng)
        metrics |= self._update_actor(obs_n, z, motions, rng)
        self._update_targets()
        self.updates += 1
        return metrics

    def fb_loss(self, obs_n, action, next_obs_n, z) -> tuple[torch.Tensor, dict[str, float]]:
        """The FB Bellman residual on M = F B^T, B's orthonormality, and the auxiliary Q loss."""
        cfg = self.cfg
        with torch.no_grad():
            next_action = self.noisy_action(next_obs_n, z)  # N x a
            target_f = self.target_forward(next_obs_n, z, next_action)  # P x N x d
            target_f_bounded = torch.zeros((), device=self.device)
            if cfg.bound_target_f:
                target_f, over = bound_norm(target_f, f_norm_bound(cfg))
                target_f_bounded = over.float().mean()
            target_b = self.target_backward(next_obs_n)  # N x d
            target_m = pessimistic(target_f @ target_b.T, cfg.fb_pessimism)  # N x N
        f = self.networks._forward_map(obs_n, z, action)  # P x N x d
        b = self.networks._backward_map(next_obs_n)  # N x d
        m = f @ b.T  # P x N x N
        n = len(obs_n)
        off_diagonal = 1.0 - torch.eye(n, device=self.device)  # N x N
        diff = m - cfg.discount * target_m  # P x N x N
        fb_offdiag = 0.5 * (diff * off_diagonal).pow(2).sum() / off_diagonal.sum()
        fb_diag = -diff.diagonal(dim1=1, dim2=2).mean() * f.shape[0]
        cov = b @ b.T  # N x N
        ortho = 0.5 * (cov * off_diagonal).pow(2).sum() / off_diagonal.sum() - cov.diagonal().mean()
        loss = fb_offdiag + fb_diag + cfg.ortho_coef * ortho
        q_loss = torch.zeros((), device=self.device)
        if cfg.q_loss_coef > 0:
            # Auxiliary TD on Q = F.z with the implicit reward B(s') Cov(B)^-1 z (as in the reference FB-CPR).
            with torch.no_grad():
                cov_b = b.T @ b / n  # d x d
                implicit_reward = (
                    b @ torch.linalg.inv(cov_b + 1e-6 * torch.eye(cfg.z_dim, device=self.device)) * z
                ).sum(-1)  # N
                next_q = pessimistic((target_f * z).sum(-1), cfg.fb_pessimism)  # N
                target_q = implicit_reward + cfg.discount * next_q  # N
                if cfg.bound_target_f:
                    q_bound = cfg.z_dim / (1.0 - cfg.discount)
                    target_q = target_q.clamp(-q_bound, q_bound)
            q = (f * z).sum(-1)  # P x N
            q_loss = 0.5 * f.shape[0] * F.mse_loss(q, target_q.expand_as(q))
            loss = loss + cfg.q_loss_coef * q_loss
        metrics = {
            "fb_loss": fb_offdiag + fb_diag,
            "fb_offdiag": fb_offdiag,
            "fb_diag": fb_diag,
            "ortho_loss": ortho,
            "q_loss": q_loss,
            "target_f_bounded": target_f_bounded,
        }
        return loss, {k: v.item() for k, v in metrics.items()}

    def _update_fb(self, obs_n, action, next_obs_n, z) -> dict[str, float]:
        loss, metrics = self.fb_loss(obs_n, action, next_obs_n, z)
        self.fb_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.fb_optimizer.step()
        return metrics

    def _update_prior(self, obs_n, action, next_obs_n, z, motions, policy_pairs, rng) -> dict[str, float]:
        """The discriminator on (motion state, motion z) against (online state, its collection z), then its critic."""
        if motions is None or policy_pairs is None:
            raise ValueError("the discriminator needs the motions and the online (obs, z) pairs")
        index = torch.from_numpy(rng.integers(0, len(motions), size=len(obs_n))).to(self.device)
        with torch.no_grad():
            prior_z = self.motion_z(motions, index)
        policy_obs = self.normalize(policy_pairs["obs"].to(self.device))
        metrics = self.prior.update_discriminator(
            self.normalize(motions.obs[index]), prior_z, policy_obs, policy_pairs["z"].to(self.device)
        )
        with torch.no_grad():
            next_action = self.noisy_action(next_obs_n, z)
        return metrics | self.prior.update_critic(obs_n, action, next_obs_n, z, next_action, pessimistic)

    def _update_actor(self, obs_n, z, motions: MotionSet | None, rng) -> dict[str, float]:
        cfg = self.cfg
        action = self.noisy_action(obs_n, z)  # N x a
        q = (self.networks._forward_map(obs_n, z, action) * z).sum(-1)  # P x N
        q_pessimistic = pessimistic(q, cfg.actor_pessimism)  # N
        # Scale-free: dividing by |Q| keeps bc_coef and anchor_coef meaningful as Q grows (as TD3+BC does).
        q_term = -q_pessimistic.mean() / q_pessimistic.abs().mean().detach().clamp(min=1e-6)
        anchor = self.networks._actor(obs_n, z).pow(2).mean()
        loss = q_term + cfg.anchor_coef * anchor
        q_disc = torch.zeros((), device=self.device)
        if self.prior is not None:
            q_disc = pessimistic(self.prior.critic(obs_n, z, action), cfg.actor_pessimism).mean()
            loss = loss - cfg.disc_coef * q_disc
        bc = torch.zeros((), device=self.device)
        if motions is not None and cfg.bc_coef > 0:
            index = torch.from_numpy(rng.integers(0, len(motions), size=cfg.bc_batch_size)).to(self.device)
            with torch.no_grad():
                z_motion = self.motion_z(motions, index)  # n x d
            predicted = self.networks._actor(self.normalize(motions.obs[index]), z_motion)  # n x a
            bc = F.mse_loss(predicted, motions.action[index])
            loss = loss + cfg.bc_coef * bc
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_optimizer.step()
        return {
            "actor_q": q_pessimistic.mean().item(),
            "actor_anchor": anchor.item(),
            "actor_bc": bc.item(),
            "actor_q_disc": q_disc.item(),
        }

    @torch.no_grad()
    def _update_targets(self) -> None:
        tau = self.cfg.target_tau
        for net, target in (
            (self.networks._forward_map, self.target_forward),
            (self.networks._backward_map, self.target_backward),
        ):
            for p, tp in zip(net.parameters(), target.parameters(), strict=True):
                tp.lerp_(p, tau)
        if self.prior is not None:
            self.prior.update_target()

    # -- acting and export ----------------------------------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs: np.ndarray, z: torch.Tensor) -> np.ndarray:
        obs_n = self.normalize(torch.from_numpy(obs).to(self.device))
        return self.networks._actor(obs_n, z.to(self.device)).cpu().numpy()

    def to_bfm(self, metadata: dict) -> BFM:
        """A frozen copy for export: the inference model never shares tensors with training."""
        return BFM(self.model_config, copy.deepcopy(self.networks).cpu(), metadata)

    def state_dict(self) -> dict:
        return {
            "networks": self.networks.state_dict(),
            "target_backward": self.target_backward.state_dict(),
            "target_forward": self.target_forward.state_dict(),
            "fb_optimizer": self.fb_optimizer.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "updates": self.updates,
            **({"prior": self.prior.state_dict()} if self.prior is not None else {}),
        }

    def warm_start(self, bfm: BFM) -> None:
        """Start from an exported model's networks (targets equal to them); the optimisers start afresh."""
        self.networks.load_state_dict(bfm.networks.state_dict())
        self.target_backward.load_state_dict(self.networks._backward_map.state_dict())
        self.target_forward.load_state_dict(self.networks._forward_map.state_dict())

    def load_state_dict(self, state: dict) -> None:
        self.networks.load_state_dict(state["networks"])
        self.target_backward.load_state_dict(state["target_backward"])
        self.target_forward.load_state_dict(state["target_forward"])
        self.fb_optimizer.load_state_dict(state["fb_optimizer"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        if self.prior is not None and "prior" in state:  # a run that switches it on later starts it afresh
            self.prior.load_state_dict(state["prior"])
        # The configured rates win over the snapshot's, so that a resumed (or forked) run can change them.
        for group, lr in zip(self.fb_optimizer.param_groups, (self.cfg.lr_f, self.cfg.lr_b), strict=True):
            group["lr"] = lr
        for group in self.actor_optimizer.param_groups:
            group["lr"] = self.cfg.lr_actor
        self.updates = state["updates"]
