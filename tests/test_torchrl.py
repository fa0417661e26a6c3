"""TorchRL on the native vector env: spec conformance and a rollout."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

pytest.importorskip("torchrl")
from torchrl.envs import GymWrapper
from torchrl.envs.utils import check_env_specs

from conftest import SMALL


@pytest.mark.parametrize("observation", ["state", "pixels", "both"])
def test_gym_wrapper_check_env_specs(observation: str) -> None:
    env = GymWrapper(
        gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=4, observation=observation, frame_size=SMALL)
    )
    assert env.batch_size == torch.Size([4])
    check_env_specs(env, seed=0)


def test_gym_wrapper_same_step_check_env_specs() -> None:
    env = GymWrapper(gym.make_vec("VIRL-SweepToGoal-2debris", num_envs=2, autoreset_mode="same_step"))
    check_env_specs(env, seed=0)


def test_torchrl_rollout_crosses_episode_ends() -> None:
    env = GymWrapper(gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=4, embodiment="longstick"))
    env.set_seed(0)
    steps = 2 * env._env.unwrapped.max_episode_steps + 5
    td = env.rollout(steps, break_when_any_done=False)
    assert td.batch_size == torch.Size([4, steps])
    assert td["next", "truncated"].sum() == 2 * 4
    assert not td["next", "terminated"].any()
    assert td["observation"].dtype == torch.float32
