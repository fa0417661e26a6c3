"""Bad input gives typed exceptions under ``virl.VirlError`` (and ``ValueError``), never a crash."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import virl


@pytest.fixture
def env() -> gym.Env:
    e = gym.make("VIRL-SweepToGoal-3debris", disable_env_checker=True)
    e.reset(seed=0)
    return e


@pytest.fixture
def envs() -> gym.vector.VectorEnv:
    e = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=2)
    e.reset(seed=0)
    return e


def test_exception_tree() -> None:
    for cls in (virl.InputError, virl.ConfigError, virl.ActionError):
        assert issubclass(cls, virl.VirlError) and issubclass(cls, ValueError)
    assert issubclass(virl.EpisodeOverError, virl.VirlError)
    assert not issubclass(virl.EpisodeOverError, ValueError)


@pytest.mark.parametrize(
    "action",
    [
        np.zeros(2, dtype=np.float32),  # too short for the gripper
        np.zeros(4, dtype=np.float32),
        np.zeros((1, 3), dtype=np.float32),
        np.float32(0.0),
        [],
    ],
)
def test_wrong_shaped_action(env: gym.Env, action: object) -> None:
    with pytest.raises(virl.ActionError, match="shape"):
        env.step(action)


@pytest.mark.parametrize(
    "action",
    [
        np.array(["a", "b", "c"]),
        np.array([1 + 1j, 0, 0]),
        np.array([True, False, True]),
        np.array([object(), None, 1], dtype=object),
        "abc",
        None,
        [[1.0], [2.0, 3.0]],  # ragged
    ],
)
def test_wrong_dtype_action(env: gym.Env, action: object) -> None:
    with pytest.raises(virl.ActionError):
        env.step(action)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e39])
def test_non_finite_action(env: gym.Env, bad: float) -> None:
    action = np.array([0.0, bad, 0.0])
    with pytest.raises(virl.ActionError, match="not finite"):
        env.step(action)
    # Nothing moved: the env still steps normally.
    assert env.unwrapped.native.steps == 0
    env.step(np.zeros(3, dtype=np.float32))


def test_other_numeric_dtypes_are_accepted(env: gym.Env) -> None:
    env.step(np.zeros(3, dtype=np.float64))
    env.step(np.zeros(3, dtype=np.int64))
    env.step([0.5, -0.5, 0.0])


def test_native_layer_rejects_non_float32_directly() -> None:
    native = virl._native.Env(virl.EnvConfig(), 32)
    with pytest.raises(virl.ActionError, match="float32"):
        native.step(np.zeros(3, dtype=np.float64))  # type: ignore[arg-type]
    with pytest.raises(virl.ActionError, match="float32"):
        native.step([0.0, 0.0, 0.0])  # type: ignore[arg-type]


def test_vec_env_bad_actions(envs: gym.vector.VectorEnv) -> None:
    with pytest.raises(virl.ActionError, match="shape"):
        envs.step(np.zeros((3, 3), dtype=np.float32))
    with pytest.raises(virl.ActionError, match="shape"):
        envs.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(virl.ActionError):
        envs.step(np.full((2, 3), "x"))
    bad = np.zeros((2, 3), dtype=np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(virl.ActionError, match="component 5"):
        envs.step(bad)
    envs.step(np.zeros((2, 3), dtype=np.float32))


def test_vec_env_bad_reset_mask(envs: gym.vector.VectorEnv) -> None:
    with pytest.raises(virl.InputError):
        envs.reset(options={"reset_mask": np.array([True, False, True])})
    with pytest.raises(ValueError):
        envs.reset(seed=[1, 2, 3])


def test_stepping_past_the_end(env: gym.Env) -> None:
    for _ in range(env.unwrapped.max_episode_steps):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(virl.EpisodeOverError, match="reset"):
        env.step(np.zeros(3, dtype=np.float32))
    env.reset()
    env.step(np.zeros(3, dtype=np.float32))


def test_vec_env_disabled_autoreset_requires_reset(envs: gym.vector.VectorEnv) -> None:
    for _ in range(envs.unwrapped.max_episode_steps):
        _, _, _, truncated, _ = envs.step(np.zeros((2, 3), dtype=np.float32))
    assert truncated.all()
    with pytest.raises(virl.EpisodeOverError):
        envs.step(np.zeros((2, 3), dtype=np.float32))
    envs.reset(options={"reset_mask": np.array([True, True])})
    envs.step(np.zeros((2, 3), dtype=np.float32))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"embodiment": "tank"},
        {"variant": "nope"},
        {"layout": "diagonal"},
        {"reward": "huge"},
        {"debris_shape": "blob"},
        {"goal_colour": "purple"},
        {"num_debris": 0},
        {"num_debris": 99},
        {"max_episode_steps": 0},
        {"variant": "same_shape", "same_shape_k": 3},
        {"frame_size": 4},
        {"frame_size": 100_000},
        {"observation": "depth"},
        {"render_mode": "human"},
    ],
)
def test_bad_config(kwargs: dict[str, object]) -> None:
    with pytest.raises(virl.ConfigError):
        virl.SweepToGoalEnv(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(virl.ConfigError):
        virl.SweepToGoalVecEnv(2, **kwargs)  # type: ignore[arg-type]


def test_unknown_name_lists_valid_ones() -> None:
    with pytest.raises(ValueError, match="gripper, shortstick, mediumstick, longstick"):
        gym.make("VIRL-SweepToGoal-3debris", embodiment="tank")


def test_bad_vec_args() -> None:
    with pytest.raises(virl.ConfigError):
        virl.SweepToGoalVecEnv(0)
    with pytest.raises(virl.ConfigError):
        virl.SweepToGoalVecEnv(2, autoreset_mode="next_step")
