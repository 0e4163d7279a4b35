"""The tiny trainer config the training tests share: seconds per run on one CPU."""

from training.config import TrainConfig


def tiny(tmp_path, **overrides) -> TrainConfig:
    options = {
        "run_dir": str(tmp_path / "run"),
        "num_envs": 2,
        "z_dim": 8,
        "hidden_dim": 32,
        "b_hidden_dim": 32,
        "batch_size": 32,
        "bc_batch_size": 16,
        "warmup_steps": 0,
        "buffer_capacity": 5_000,
        "motion_episodes_per_script": 1,
        "buffer_export_size": 200,
        "eval_every": 0,
        "log_every": 5,
        "snapshot_minutes": 1e9,
        "total_updates": 20,
    }
    return TrainConfig(**(options | overrides))
