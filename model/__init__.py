"""The frozen forward-backward humanoid model: networks, checkpoints, zero-shot inference (torch only)."""

from model.bfm import BFM
from model.checkpoint import CheckpointError, load, load_inference_buffer, save, save_inference_buffer
from model.config import ConfigError, ModelConfig
from model.networks import FBNetworks

__all__ = [
    "BFM",
    "CheckpointError",
    "ConfigError",
    "FBNetworks",
    "ModelConfig",
    "load",
    "load_inference_buffer",
    "save",
    "save_inference_buffer",
]
