"""Observations always lie in their spaces; info carries score, success and boxes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from conftest import OBSERVATIONS, SMALL


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("embodiment", ["gripper", "longstick"])
def test_single_env_observations_in_space(env_id: str, observation: str, embodiment: str) -> None:
    env = gym.make(env_id, observation=observation, embodiment=embodiment, frame_size=SMALL)
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    env.action_space.seed(0)
    for _ in range(env.unwrapped.max_episode_steps):
        # Extreme actions too: clipped by Rust, never outside the space.
        action = env.action_space.sample() * 3.0
        obs, _, _, truncated, info = env.step(action)
        assert obs in env.observation_space
        assert 0.0 <= info["eval_score"] <= 1.0
        assert info["is_success"] == (info["eval_score"] >= 1.0)
    assert truncated


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("autoreset_mode", ["disabled", "same_step"])
def test_vec_env_observations_in_space(observation: str, autoreset_mode: str) -> None:
    envs = gym.make_vec(
        "VIRL-SweepToGoal-3debris",
        num_envs=3,
        observation=observation,
        frame_size=SMALL,
        autoreset_mode=autoreset_mode,
    )
    obs, _ = envs.reset(seed=0)
    assert obs in envs.observation_space
    for _ in range(2 * envs.unwrapped.max_episode_steps):
        obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert obs in envs.observation_space
        assert rewards.dtype == np.float32 and rewards.shape == (3,)
        assert terminated.dtype == np.bool_ and not terminated.any()
        assert info["eval_score"].shape == (3,)
        if truncated.any() and autoreset_mode == "disabled":
            obs, _ = envs.reset(options={"reset_mask": truncated})
            assert obs in envs.observation_space


def test_frames_are_fresh_arrays_each_step() -> None:
    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=2, observation="both", frame_size=SMALL)
    a, _ = envs.reset(seed=0)
    b, *_ = envs.step(envs.action_space.sample())
    assert not np.shares_memory(a["pixels"], b["pixels"])
    assert not np.shares_memory(a["state"], b["state"])
    env = gym.make("VIRL-SweepToGoal-3debris", observation="pixels", frame_size=SMALL)
    c, _ = env.reset(seed=0)
    d, *_ = env.step(env.action_space.sample())
    assert not np.shares_memory(c, d)


def test_info_boxes_on_request() -> None:
    env = gym.make("VIRL-SweepToGoal-3debris", observation="pixels", frame_size=64, with_boxes=True)
    _, info = env.reset(seed=0)
    boxes = info["object_boxes"]
    n_obj = env.unwrapped.native_spec.num_objects
    assert boxes["bbox_xyxy_px"].shape == (n_obj, 4)
    assert boxes["bbox_xyxy_px"].dtype == np.float32
    assert boxes["class"] == ["agent", "debris", "debris", "debris", "goal"]
    assert list(boxes["id"]) == list(range(n_obj))
    assert ((boxes["bbox_xyxy_px"] >= 0) & (boxes["bbox_xyxy_px"] <= 64)).all()
    _, _, _, _, info = env.step(env.action_space.sample())
    assert "object_boxes" in info
    assert "object_boxes" not in gym.make("VIRL-SweepToGoal-3debris").reset(seed=0)[1]

    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=2, with_boxes=True)
    _, info = envs.reset(seed=0)
    assert len(info["object_boxes"]) == 2
    _, _, _, _, info = envs.step(envs.action_space.sample())
    assert info["object_boxes"][1]["bbox_xyxy_px"].shape == (n_obj, 4)


def test_render_rgb_array() -> None:
    env = gym.make("VIRL-SweepToGoal-3debris", render_mode="rgb_array", frame_size=48)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 48, 3) and frame.dtype == np.uint8
    assert frame.std() > 0  # not a blank image
    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=2, render_mode="rgb_array", frame_size=48)
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and frames[0].shape == (48, 48, 3)
    # Rendering does not step: the state is unchanged.
    s0 = envs.unwrapped.native.reset(np.zeros(2, dtype=bool))[0]
    envs.render()
    s1 = envs.unwrapped.native.reset(np.zeros(2, dtype=bool))[0]
    assert np.array_equal(s0, s1)


def test_same_shape_state_has_target_flags() -> None:
    env = gym.make("VIRL-SweepToGoal-SameShape-v0")
    obs, _ = env.reset(seed=0)
    flags = obs[-3:]
    assert sorted(flags.tolist()) == [0.0, 1.0, 1.0]
