"""The pieces of the FB update against the reference FB-CPR's definitions, computed independently here."""

import torch

from training.config import TrainConfig
from training.fb import FBAgent, bound_norm, f_norm_bound, pessimistic


def agent(**overrides) -> FBAgent:
    torch.manual_seed(0)
    cfg = TrainConfig(z_dim=8, hidden_dim=32, b_hidden_dim=32, **overrides)
    return FBAgent(cfg, obs_dim=10, action_dim=4)


def test_pessimism_is_half_the_absolute_gap_of_two_members():
    q = torch.tensor([[1.0, 5.0, -2.0], [3.0, 1.0, -2.0]])  # P=2 x N=3
    expected = torch.tensor([2.0 - 0.5 * 2.0, 3.0 - 0.5 * 4.0, -2.0])
    torch.testing.assert_close(pessimistic(q, 0.5), expected)
    # More members: the mean absolute difference over ordered pairs of distinct members.
    q3 = torch.tensor([[0.0], [1.0], [3.0]])
    gap = (1 + 3 + 2) * 2 / 6
    torch.testing.assert_close(pessimistic(q3, 1.0), torch.tensor([4 / 3 - gap]))


def test_the_actor_learns_where_its_noisy_action_saturates():
    # Noise far beyond [-1, 1]: nearly every action saturates. A hard clamp would pass no gradient back.
    a = agent(actor_std=10.0, noise_clip=10.0)
    obs, z = torch.randn(64, 10), torch.randn(64, 8)
    noisy = a.noisy_action(obs, z)
    assert (noisy.abs() >= 1.0).float().mean() > 0.8 and noisy.abs().max() <= 1.0
    params = list(a.networks._actor.parameters())
    got = torch.autograd.grad(noisy.sum(), params)
    want = torch.autograd.grad(a.networks._actor(obs, z).sum(), params)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w)


def test_the_normaliser_sees_next_observations_too():
    a = agent()
    obs, next_obs = torch.zeros(256, 10), torch.full((256, 10), 4.0)
    a.update(
        {"obs": obs, "action": torch.zeros(256, 4), "next_obs": next_obs},
        motions=None,
        rng=__import__("numpy").random.default_rng(0),
    )
    # One BatchNorm step (momentum 0.01) over both halves moves the mean from 0 towards their mean, 2.
    torch.testing.assert_close(a.networks._obs_normalizer.running_mean, torch.full((10,), 0.02))


def test_a_frozen_normaliser_keeps_the_statistics_it_started_with():
    a = agent(freeze_normalizer=True)
    before = {k: v.clone() for k, v in a.networks._obs_normalizer.state_dict().items()}
    a.update(
        {"obs": torch.zeros(256, 10), "action": torch.zeros(256, 4), "next_obs": torch.full((256, 10), 4.0)},
        motions=None,
        rng=__import__("numpy").random.default_rng(0),
    )
    for name, value in a.networks._obs_normalizer.state_dict().items():
        torch.testing.assert_close(value, before[name])


def test_target_f_is_bounded_by_its_reachable_norm():
    cfg = TrainConfig(z_dim=64, discount=0.98)
    bound = f_norm_bound(cfg)
    assert abs(bound - 8.0 / 0.02) < 1e-9  # sqrt(64) / (1 - 0.98): |F.z| <= 64 / 0.02 = 3200 for |z| = 8
    f = torch.tensor([[3.0, 4.0], [300.0, 400.0]])  # norms 5 and 500
    bounded, over = bound_norm(f, 50.0)
    torch.testing.assert_close(bounded, torch.tensor([[3.0, 4.0], [30.0, 40.0]]))
    assert over.tolist() == [False, True]


def test_a_diverged_target_does_not_drive_the_aux_q_loss_past_the_bound():
    # A target F scaled far beyond any reachable value: with the bound the aux Q target stays within d / (1 - gamma).
    a = agent(q_loss_coef=1.0)
    with torch.no_grad():
        for p in a.target_forward.Fs[-1].parameters():
            p.mul_(1e4)
    obs, z = torch.randn(32, 10), torch.nn.functional.normalize(torch.randn(32, 8), dim=1) * 8**0.5
    action = torch.rand(32, 4) * 2 - 1
    _, bounded = a.fb_loss(obs, action, obs, z)
    a.cfg.bound_target_f = False
    _, unbounded = a.fb_loss(obs, action, obs, z)
    assert bounded["target_f_bounded"] > 0.9
    assert unbounded["q_loss"] > 100 * bounded["q_loss"]
