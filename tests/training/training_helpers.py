"""The tiny trainer config the training tests share: seconds per run on one CPU."""

from training.config import TrainConfig


def _tiny_options(tmp_path, overrides: dict) -> dict:
    return {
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
    } | overrides


def tiny(tmp_path, **overrides) -> TrainConfig:
    return TrainConfig(**_tiny_options(tmp_path, overrides))


def tiny_args(tmp_path, **overrides) -> list[str]:
    """The same config as `python -m training.train` flags."""
    return [f"--{name.replace('_', '-')}={value}" for name, value in _tiny_options(tmp_path, overrides).items()]
