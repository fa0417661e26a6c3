"""The native vector env: autoreset modes, masked resets, metadata."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

import virl
from conftest import SMALL, rollout, same


def test_make_vec_uses_the_native_vector_env() -> None:
    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=4)
    assert isinstance(envs.unwrapped, virl.SweepToGoalVecEnv)
    assert envs.num_envs == 4
    assert envs.autoreset_mode == AutoresetMode.DISABLED
    assert envs.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    same = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=4, autoreset_mode=AutoresetMode.SAME_STEP)
    assert same.autoreset_mode == same.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert envs.single_action_space.shape == (3,)
    assert envs.action_space.shape == (4, 3)


def test_masked_reset_only_resets_masked_envs() -> None:
    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=3, observation="both", frame_size=SMALL)
    envs.reset(seed=0)
    for _ in range(5):
        obs, *_ = envs.step(np.ones((3, 3), dtype=np.float32))
    fresh, _ = gym.make_vec(
        "VIRL-SweepToGoal-3debris", num_envs=3, observation="both", frame_size=SMALL
    ).reset(seed=100)
    mask = np.array([False, True, False])
    out, _ = envs.reset(seed=100, options={"reset_mask": mask})
    for i in range(3):
        src = fresh if mask[i] else obs
        assert np.array_equal(out["state"][i], src["state"][i])
        assert np.array_equal(out["pixels"][i], src["pixels"][i])


def test_same_step_autoreset() -> None:
    envs = gym.make_vec(
        "VIRL-SweepToGoal-2debris",
        num_envs=2,
        observation="both",
        frame_size=SMALL,
        max_episode_steps=5,
        autoreset_mode="same_step",
    )
    obs, _ = envs.reset(seed=3)
    reference = gym.make(
        "VIRL-SweepToGoal-2debris", observation="both", frame_size=SMALL, max_episode_steps=5
    )
    ref_obs, _ = reference.reset(seed=3)
    actions = np.full((2, 3), 0.7, dtype=np.float32)
    for t in range(1, 6):
        obs, _, _, truncated, info = envs.step(actions)
        ref_obs, _, _, ref_trunc, ref_info = reference.step(actions[0])
        assert truncated.all() == (t == 5) == ref_trunc
    # The final observation is the last one of the old episode, the returned one a new episode's.
    assert info["_final_obs"].all()
    assert np.array_equal(info["final_obs"][0]["state"], ref_obs["state"])
    assert np.array_equal(info["final_obs"][0]["pixels"], ref_obs["pixels"])
    assert info["final_info"]["eval_score"][0] == ref_info["eval_score"]
    assert not np.array_equal(obs["state"][0], ref_obs["state"])
    # Stepping on works without an explicit reset.
    obs, _, _, truncated, info = envs.step(actions)
    assert not truncated.any() and "final_obs" not in info


def test_reset_seeds_each_env() -> None:
    envs = gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=3)
    a, _ = envs.reset(seed=[7, 8, 9])
    b, _ = envs.reset(seed=7)
    assert np.array_equal(a, b)


def test_threads_step_concurrently_with_the_gil_released() -> None:
    import threading

    def make() -> gym.vector.VectorEnv:
        return gym.make_vec("VIRL-SweepToGoal-3debris", num_envs=2, observation="both", frame_size=SMALL)

    results: dict[int, list[object]] = {}

    def run(seed: int) -> None:
        results[seed] = rollout(make(), seed, 40)

    threads = [threading.Thread(target=run, args=(s,)) for s in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for seed in (1, 2):
        assert same(results[seed], rollout(make(), seed, 40))


def test_native_vector_env_matches_gymnasium_sync_vector_env() -> None:
    kwargs = {"num_envs": 2, "observation": "both", "frame_size": SMALL}
    sync = gym.make_vec("VIRL-SweepToGoal-3debris", vectorization_mode="sync", **kwargs)
    native = gym.make_vec("VIRL-SweepToGoal-3debris", **kwargs)
    a, _ = sync.reset(seed=5)
    b, _ = native.reset(seed=5)
    actions = np.random.default_rng(5).uniform(-1, 1, size=(20, 2, 3)).astype(np.float32)
    for act in actions:
        assert same([a], [b])
        a, ra, *_ = sync.step(act)
        b, rb, *_ = native.step(act)
        assert np.array_equal(ra, rb)
