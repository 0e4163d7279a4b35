"""FB-CPR's discriminator and critic on tiny sizes: the pieces against independent formulas, and a run with it on."""

import numpy as np
import torch
from training_helpers import tiny

from training.config import TrainConfig
from training.discriminator import DiscriminatorPrior
from training.train import Run


def prior(**overrides) -> DiscriminatorPrior:
    torch.manual_seed(0)
    cfg = TrainConfig(z_dim=4, hidden_dim=16, disc_hidden_dim=16, **overrides)
    return DiscriminatorPrior(cfg, obs_dim=6, action_dim=3, device=torch.device("cpu"))


def test_the_reward_is_the_log_ratio_of_the_discriminator():
    p = prior()
    obs, z = torch.randn(10, 6), torch.randn(10, 4)
    d = torch.sigmoid(p.discriminator.logits(obs, z))
    torch.testing.assert_close(p.discriminator.reward(obs, z), torch.log(d / (1 - d)), rtol=1e-4, atol=1e-4)


def test_the_gradient_penalty_of_a_linear_discriminator_is_its_weight_norm_less_one_squared():
    p = prior()
    linear = torch.nn.Linear(10, 1)
    p.discriminator.net = linear  # logits = w . [obs, z] + b: the same gradient w everywhere
    a, b = torch.randn(8, 6), torch.randn(8, 6)
    penalty = p.gradient_penalty(a, torch.randn(8, 4), b, torch.randn(8, 4))
    torch.testing.assert_close(penalty, (linear.weight.norm() - 1) ** 2)


def test_the_discriminator_tells_prior_pairs_from_policy_pairs():
    p = prior(lr_discriminator=3e-3)
    prior_obs, policy_obs = torch.randn(64, 6) + 2.0, torch.randn(64, 6) - 2.0
    z = torch.randn(64, 4)
    for _ in range(100):
        p.update_discriminator(prior_obs, z, policy_obs, z)
    assert (p.discriminator.reward(prior_obs, z) > 0).float().mean() > 0.9
    assert (p.discriminator.reward(policy_obs, z) < 0).float().mean() > 0.9


def test_a_run_with_the_discriminator_trains_it_and_resumes_it(tmp_path):
    options = {"disc_hidden_dim": 32, "buffer_capacity": 2_000, "buffer_export_size": 100, "discriminator": True}
    run = Run(tiny(tmp_path, **options, total_updates=6))
    run.train()
    # The online rows carry the z they were collected under (the discriminator's policy pairs).
    assert "z" in run.buffer.fields and np.abs(run.buffer.arrays["z"][: run.buffer.size]).sum() > 0
    logged = [line for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines() if "disc_prior_loss" in line]
    assert logged and "actor_q_disc" in logged[-1] and "critic_loss" in logged[-1]
    weights = {k: v.clone() for k, v in run.agent.prior.critic.state_dict().items()}
    resumed = Run(tiny(tmp_path, **options, total_updates=8))
    assert all(torch.equal(resumed.agent.prior.critic.state_dict()[k], v) for k, v in weights.items())
