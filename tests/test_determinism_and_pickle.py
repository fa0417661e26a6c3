"""Same seed gives identical rollouts, different seeds differ; environments pickle."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

import virl
from conftest import OBSERVATIONS, SMALL, rollout, same


@pytest.mark.parametrize("observation", OBSERVATIONS)
def test_same_seed_same_rollout(env_id: str, observation: str) -> None:
    make = lambda: gym.make(env_id, observation=observation, frame_size=SMALL)  # noqa: E731
    a, b = rollout(make(), 3, 30), rollout(make(), 3, 30)
    assert same(a, b)
    c = rollout(make(), 4, 30)
    assert not same(a, c)


def test_reseeding_the_same_env_repeats_the_episode() -> None:
    env = gym.make("VIRL-SweepToGoal-3debris", observation="both", frame_size=SMALL)
    assert same(rollout(env, 11, 20), rollout(env, 11, 20))


def test_vec_env_same_seed_same_rollout() -> None:
    make = lambda: gym.make_vec(  # noqa: E731
        "VIRL-SweepToGoal-3debris", num_envs=3, observation="both", frame_size=SMALL
    )
    assert same(rollout(make(), 5, 20), rollout(make(), 5, 20))
    assert not same(rollout(make(), 5, 20), rollout(make(), 6, 20))


def test_vec_env_matches_single_envs() -> None:
    """Env i of a vector env seeded s behaves as a single env seeded s + i."""
    n, seed = 3, 21
    envs = gym.make_vec("VIRL-SweepToGoal-2debris", num_envs=n, observation="both", frame_size=SMALL)
    singles = [gym.make("VIRL-SweepToGoal-2debris", observation="both", frame_size=SMALL) for _ in range(n)]
    obs, _ = envs.reset(seed=seed)
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=seed + i)
        assert np.array_equal(o["state"], obs["state"][i])
        assert np.array_equal(o["pixels"], obs["pixels"][i])
    rng = np.random.default_rng(0)
    for _ in range(10):
        actions = rng.uniform(-1, 1, size=envs.action_space.shape).astype(np.float32)
        obs, rewards, _, _, info = envs.step(actions)
        for i, e in enumerate(singles):
            o, r, _, _, inf = e.step(actions[i])
            assert np.array_equal(o["state"], obs["state"][i])
            assert np.array_equal(o["pixels"], obs["pixels"][i])
            assert r == rewards[i]
            assert inf["eval_score"] == info["eval_score"][i]


@pytest.mark.parametrize("observation", OBSERVATIONS)
def test_env_pickles(env_id: str, observation: str) -> None:
    env = gym.make(env_id, observation=observation, frame_size=SMALL)
    clone = pickle.loads(pickle.dumps(env))
    assert same(rollout(env, 8, 10), rollout(clone, 8, 10))
    # Unseeded resets continue the same stream in both.
    fresh = gym.make(env_id, observation=observation, frame_size=SMALL)
    fresh_clone = pickle.loads(pickle.dumps(fresh))
    assert same([fresh.reset()[0]], [fresh_clone.reset()[0]])


def test_vec_env_and_config_pickle() -> None:
    envs = gym.make_vec("VIRL-SweepToGoal-4debris", num_envs=2, autoreset_mode="same_step")
    clone = pickle.loads(pickle.dumps(envs))
    assert clone.autoreset_mode == envs.autoreset_mode
    assert same(rollout(envs, 2, 10), rollout(clone, 2, 10))
    cfg = virl.EnvConfig(embodiment="longstick", num_debris=5, variant="shape")
    assert pickle.loads(pickle.dumps(cfg)) == cfg
