"""Every registered id: gymnasium's ``check_env`` with no warnings, and the id table itself."""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import virl
from conftest import OBSERVATIONS, SMALL


def test_every_k_debris_id_is_registered() -> None:
    for k in range(1, 7):
        assert f"VIRL-SweepToGoal-{k}debris" in gym.registry
    assert "VIRL-SweepToGoal-SameShape-v0" in gym.registry
    assert "VIRL-SweepToGoal-DomainShift-v0" in gym.registry
    for env_id in virl.ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.vector_entry_point is not None
        # Episode length is the native spec's, never registered in Python.
        assert spec.max_episode_steps is None


@pytest.mark.parametrize("observation", OBSERVATIONS)
def test_check_env_passes_without_warnings(env_id: str, observation: str) -> None:
    env = gym.make(env_id, observation=observation, frame_size=SMALL, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("embodiment", ["gripper", "shortstick", "mediumstick", "longstick"])
def test_check_env_every_embodiment(embodiment: str) -> None:
    env = gym.make("VIRL-SweepToGoal-3debris", embodiment=embodiment, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_make_with_checker_and_default_wrappers_gives_no_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("VIRL-SweepToGoal-2debris", render_mode="rgb_array")
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.render()


@pytest.mark.parametrize(
    ("embodiment", "steps"),
    [("gripper", 100), ("shortstick", 100), ("mediumstick", 100), ("longstick", 50)],
)
def test_episode_length_comes_from_the_native_spec(embodiment: str, steps: int) -> None:
    env = gym.make("VIRL-SweepToGoal-1debris", embodiment=embodiment)
    assert env.unwrapped.max_episode_steps == env.unwrapped.native_spec.max_episode_steps == steps
    env.reset(seed=0)
    for t in range(1, steps + 1):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == steps)


def test_max_episode_steps_kwarg_reaches_rust() -> None:
    env = virl.SweepToGoalEnv(max_episode_steps=7)
    assert env.max_episode_steps == 7
    envs = gym.make_vec("VIRL-SweepToGoal-1debris", num_envs=2, max_episode_steps=7)
    assert envs.unwrapped.max_episode_steps == 7


def test_paper_tasks_are_reachable_by_id() -> None:
    same_shape = gym.make("VIRL-SweepToGoal-SameShape-v0").unwrapped
    assert same_shape.config.variant == "same_shape"
    assert same_shape.config.num_debris == 3
    assert same_shape.config.to_dict()["same_shape_k"] == 2
    shift = gym.make("VIRL-SweepToGoal-DomainShift-v0").unwrapped
    assert shift.config.variant == "domain_shift"
    task1 = gym.make("VIRL-SweepToGoal-3debris", embodiment="shortstick").unwrapped
    assert (task1.config.num_debris, task1.config.embodiment) == (3, "shortstick")


def test_native_names_match_kwargs() -> None:
    n = virl._native
    assert n.EMBODIMENTS == ["gripper", "shortstick", "mediumstick", "longstick"]
    assert set(n.VARIANTS) == {"standard", "shape", "colour", "domain_shift", "same_shape"}
    for variant in n.VARIANTS:
        kwargs = {"variant": variant, "num_debris": 3}
        virl.SweepToGoalEnv(**kwargs).reset(seed=0)  # type: ignore[arg-type]
