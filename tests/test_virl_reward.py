"""reward="virl": the learned reward in the env and the vector env, against the reward model
applied by hand to frames the environment renders."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import virl


def test_builtin_encoders_load_by_name_and_default_to_the_unseen_embodiment() -> None:
    assert sorted(virl.BUILTIN_ENCODERS) == ["gripper", "longstick", "mediumstick", "shortstick"]
    for name in virl.BUILTIN_ENCODERS:
        env = gym.make("VIRL-SweepToGoal-3debris", reward="virl", embodiment=name)
        model = env.unwrapped.reward_model  # type: ignore[attr-defined]
        assert model.source == f"builtin:{name}"
        assert model.embedding_dim == len(model.goal()["goal"])
    plain = gym.make("VIRL-SweepToGoal-3debris")
    assert plain.unwrapped.reward_model is None  # type: ignore[attr-defined]


def test_step_reward_is_the_model_applied_to_the_rendered_frame_after_the_step() -> None:
    model = virl.RewardModel("builtin:gripper")
    size = model.render_size_px
    env = gym.make("VIRL-SweepToGoal-3debris", reward="virl", embodiment="gripper")
    twin = gym.make("VIRL-SweepToGoal-3debris", embodiment="gripper", frame_size=size, with_boxes=True)
    env.reset(seed=3)
    twin.reset(seed=3)
    rng = np.random.default_rng(0)
    frames, boxes, got, env_rewards = [], [], [], []
    for _ in range(6):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        _, r, _, _, info = env.step(a)
        _, r_env, _, _, tinfo = twin.step(a)
        got.append(r)
        env_rewards.append(r_env)
        assert info["env_reward"] == pytest.approx(r_env)
        assert info["eval_score"] == tinfo["eval_score"]
        frames.append(twin.unwrapped.native.render())  # type: ignore[attr-defined]
        boxes.append(tinfo["object_boxes"])
    want = model.rewards(np.stack(frames), boxes)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(got, env_rewards), "the learned reward must replace the env's"


def test_vector_env_batches_the_same_rewards_as_single_envs_and_keeps_env_rewards() -> None:
    n = 3
    envs = gym.make_vec(
        "VIRL-SweepToGoal-2debris",
        num_envs=n,
        reward="virl",
        embodiment="shortstick",
        autoreset_mode=AutoresetMode.SAME_STEP,
        max_episode_steps=4,
    )
    singles = [
        gym.make("VIRL-SweepToGoal-2debris", reward="virl", embodiment="shortstick", max_episode_steps=4)
        for _ in range(n)
    ]
    envs.reset(seed=10)
    for i, e in enumerate(singles):
        e.reset(seed=10 + i)
    rng = np.random.default_rng(1)
    for t in range(6):
        a = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        _, r, _, trunc, info = envs.step(a)
        for i, e in enumerate(singles):
            _, ri, _, ti, ii = e.step(a[i])
            assert r[i] == pytest.approx(ri, rel=1e-5, abs=1e-6), (t, i)
            assert info["env_reward"][i] == pytest.approx(ii["env_reward"])
            if ti:
                e.reset(seed=None)
        assert r.dtype == np.float32 and np.isfinite(r).all()
        if trunc.any():
            # the same-step reset must not change the reward of the final frame
            assert "final_obs" in info
            break


def test_pixel_observations_at_the_render_size_reuse_the_frame() -> None:
    size = virl.RewardModel("builtin:longstick").render_size_px
    a = gym.make_vec("VIRL-SweepToGoal-1debris", num_envs=2, reward="virl", embodiment="longstick")
    b = gym.make_vec(
        "VIRL-SweepToGoal-1debris",
        num_envs=2,
        reward="virl",
        embodiment="longstick",
        observation="pixels",
        frame_size=size,
    )
    a.reset(seed=5)
    b.reset(seed=5)
    act = np.full(a.action_space.shape, 0.5, dtype=np.float32)
    for _ in range(3):
        ra = a.step(act)[1]
        rb = b.step(act)[1]
        np.testing.assert_array_equal(ra, rb)


def test_bad_encoders_are_clear_errors(tmp_path: object) -> None:
    with pytest.raises(virl.EncoderError, match="not an encoder folder"):
        gym.make("VIRL-SweepToGoal-1debris", reward="virl", encoder="/no/such/folder")
    with pytest.raises(virl.InputError, match="unknown built-in encoder"):
        gym.make("VIRL-SweepToGoal-1debris", reward="virl", encoder="builtin:robot")
    with pytest.raises(virl.ConfigError, match='only used with reward="virl"'):
        gym.make("VIRL-SweepToGoal-1debris", encoder="builtin:gripper")
    model = virl.RewardModel("builtin:gripper")
    with pytest.raises(virl.InputError, match="one boxes dict per frame"):
        model.rewards(np.zeros((2, 64, 64, 3), dtype=np.uint8), [])
    with pytest.raises(virl.InputError, match="unknown object class"):
        model.rewards(
            np.zeros((1, 64, 64, 3), dtype=np.uint8),
            [{"class": ["robot"], "bbox_xyxy_px": np.zeros((1, 4), dtype=np.float32)}],
        )


def test_missed_detections_change_the_reward_and_repeat_per_seed() -> None:
    kw = {"reward": "virl", "embodiment": "mediumstick"}
    clean = gym.make("VIRL-SweepToGoal-3debris", **kw)
    a = gym.make("VIRL-SweepToGoal-3debris", missed_detection_p=0.5, **kw)
    b = gym.make("VIRL-SweepToGoal-3debris", missed_detection_p=0.5, **kw)
    rs: list[list[float]] = [[], [], []]
    for e in (clean, a, b):
        e.reset(seed=0)
    for _ in range(5):
        act = np.array([1.0, 0.2], dtype=np.float32)
        for k, e in enumerate((clean, a, b)):
            rs[k].append(e.step(act)[1])
    assert rs[1] == rs[2], "the same seed gives the same missed detections"
    assert rs[0] != rs[1]


def test_the_vector_env_times_its_steps_by_part() -> None:
    # The native env's timers: the simulator always; the learned reward's rendering only when
    # the observations are not already frames at the model's size; its model only with one.
    size = virl.RewardModel("builtin:longstick").render_size_px
    kinds = {
        "env": {},
        "virl": {"reward": "virl"},
        "virl, pixels at the model's size": {"reward": "virl", "observation": "pixels", "frame_size": size},
    }
    timings = {}
    for kind, kwargs in kinds.items():
        envs = gym.make_vec("VIRL-SweepToGoal-1debris", num_envs=2, embodiment="longstick", **kwargs)
        envs.reset(seed=5)
        act = np.full(envs.action_space.shape, 0.5, dtype=np.float32)
        for _ in range(4):
            envs.step(act)
        timings[kind] = envs.unwrapped.native.step_timings()
    for kind, t in timings.items():
        assert t["steps"] == 4 and t["env_step_s"] > 0.0, kind
    assert timings["env"]["reward_render_s"] == 0.0 and timings["env"]["reward_model_s"] == 0.0
    assert timings["virl"]["reward_render_s"] > 0.0 and timings["virl"]["reward_model_s"] > 0.0
    reused = timings["virl, pixels at the model's size"]
    assert reused["reward_render_s"] == 0.0 and reused["reward_model_s"] > 0.0
