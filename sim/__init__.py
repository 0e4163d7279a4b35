"""The MuJoCo humanoid: backends (dm_control suite humanoid, optional HumEnv), features, rewards, poses, clips."""

from sim.features import Features, extract_features, features_from_arrays, features_to_arrays
from sim.poses import get_pose, pose_names, validate_pose
from sim.rewards import Reward, describe_rewards, parse_reward, reward_names
from sim.humanoid import DMCHumanoid, Humanoid, SimulationError, backend_ids, make_backend

__all__ = [
    "DMCHumanoid",
    "Features",
    "Humanoid",
    "Reward",
    "SimulationError",
    "backend_ids",
    "describe_rewards",
    "extract_features",
    "features_from_arrays",
    "features_to_arrays",
    "get_pose",
    "make_backend",
    "parse_reward",
    "pose_names",
    "reward_names",
    "validate_pose",
]
