"""virl: Visual-Graph Inverse RL. This package holds the Sweep-to-Goal environments (simulated
and rendered in Rust) as gymnasium envs; importing it registers them::

    import gymnasium as gym
    import virl

    env = gym.make("VIRL-SweepToGoal-3debris", embodiment="longstick", observation="pixels")
    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=8)
    learned = gym.make("VIRL-SweepToGoal-3debris", reward="virl", embodiment="gripper")
"""

from __future__ import annotations

from virl import _native
from virl._native import BUILTIN_ENCODERS, EnvConfig, EnvSpec, RewardModel
from virl.errors import (
    ActionError,
    BusyError,
    ConfigError,
    EncoderError,
    EpisodeOverError,
    InputError,
    VirlError,
)
from virl.registration import ENV_IDS, register_envs
from virl.sweep_to_goal_env import SweepToGoalEnv
from virl.sweep_to_goal_vec_env import SweepToGoalVecEnv

__version__: str = _native.__version__

__all__ = [
    "BUILTIN_ENCODERS",
    "ENV_IDS",
    "ActionError",
    "BusyError",
    "ConfigError",
    "EncoderError",
    "EnvConfig",
    "EnvSpec",
    "EpisodeOverError",
    "InputError",
    "RewardModel",
    "SweepToGoalEnv",
    "SweepToGoalVecEnv",
    "VirlError",
    "__version__",
    "register_envs",
]

register_envs()
