"""virl: Visual-Graph Inverse RL. This package holds the Sweep-to-Goal environments (simulated
and rendered in Rust) as gymnasium envs; importing it registers them::

    import gymnasium as gym
    import virl

    env = gym.make("VIRL-SweepToGoal-3debris", embodiment="longstick", observation="pixels")
    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=8)
"""

from __future__ import annotations

from virl import _native
from virl._native import EnvConfig, EnvSpec
from virl.errors import ActionError, ConfigError, EpisodeOverError, InputError, VirlError
from virl.registration import ENV_IDS, register_envs
from virl.sweep_to_goal_env import SweepToGoalEnv
from virl.sweep_to_goal_vec_env import SweepToGoalVecEnv

__version__: str = _native.__version__

__all__ = [
    "ENV_IDS",
    "ActionError",
    "ConfigError",
    "EnvConfig",
    "EnvSpec",
    "EpisodeOverError",
    "InputError",
    "SweepToGoalEnv",
    "SweepToGoalVecEnv",
    "VirlError",
    "__version__",
    "register_envs",
]

register_envs()
