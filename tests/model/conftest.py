import pytest
import torch

import model
from model.config import ActorConfig, ArchiConfig, BackwardConfig, ForwardConfig, ModelConfig


def small_config(archi: str = "simple", norm_obs: bool = True) -> ModelConfig:
    return ModelConfig(
        obs_dim=12,
        action_dim=5,
        seq_length=4,
        norm_obs=norm_obs,
        archi=ArchiConfig(
            z_dim=8,
            f=ForwardConfig(hidden_dim=16, model=archi, hidden_layers=2, embedding_layers=3),
            b=BackwardConfig(hidden_dim=16, hidden_layers=2),
            actor=ActorConfig(hidden_dim=16, model=archi, hidden_layers=2, embedding_layers=3),
        ),
    )


def random_model(archi: str = "simple", seed: int = 0) -> model.BFM:
    torch.manual_seed(seed)
    networks = model.FBNetworks(small_config(archi))
    norm = networks._obs_normalizer
    norm.running_mean.normal_()
    norm.running_var.uniform_(0.5, 2.0)
    return model.BFM(small_config(archi), networks, {"note": "test"})


@pytest.fixture
def make_model():
    return random_model


@pytest.fixture(params=["simple", "residual"])
def bfm(request) -> model.BFM:
    return random_model(request.param)
