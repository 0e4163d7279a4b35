"""The MuJoCo humanoid: backends (dm_control suite humanoid, optional HumEnv), features, rewards, poses, clips.

No torch, no web: `mujoco`, `dm_control` and numpy only.
"""

from sim.features import Features, extract_features, features_from_arrays, features_to_arrays
from sim.humanoid import DMCHumanoid, Humanoid, SimulationError, backend_ids, make_backend
from sim.motions import Clip, clip_from_qpos, clip_names, load_clip
from sim.poses import get_pose, pose_names, validate_pose
from sim.rewards import Reward, describe_rewards, parse_reward, reward_names
from sim.scripts import motion_script_names, play_motion_script

__all__ = [
    "Clip",
    "DMCHumanoid",
    "Features",
    "Humanoid",
    "Reward",
    "SimulationError",
    "backend_ids",
    "clip_from_qpos",
    "clip_names",
    "describe_rewards",
    "extract_features",
    "features_from_arrays",
    "features_to_arrays",
    "get_pose",
    "load_clip",
    "make_backend",
    "motion_script_names",
    "parse_reward",
    "play_motion_script",
    "pose_names",
    "reward_names",
    "validate_pose",
]
