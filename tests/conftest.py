"""Fixtures shared across test packages: a tiny but complete checkpoint (model, metadata, inference buffer)."""

from pathlib import Path

import pytest

from training.synthetic import synthetic_checkpoint


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A folder with config.json, model.safetensors, bfm_metadata.json and inference_buffer.safetensors."""
    return synthetic_checkpoint(tmp_path_factory.mktemp("checkpoints") / "tiny")
