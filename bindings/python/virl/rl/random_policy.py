"""The random-policy reference: mean ``eval_score`` at the end of N episodes of uniform random
actions, on the same seeded layouts as SAC's evaluation (``eval.seed_offset`` of the config).

    from virl.rl.random_policy import random_eval_score
    random_eval_score("VIRL-SweepToGoal-3debris", "gripper", episodes=50, seed=0)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

import virl  # noqa: F401  (registers the ids)

__all__ = ["EVAL_SEED_OFFSET", "random_eval_score"]

EVAL_SEED_OFFSET = 1_000_000  # sac.yaml's eval.seed_offset


def random_eval_score(
    env_id: str,
    embodiment: str,
    episodes: int = 50,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
) -> dict[str, float]:
    """One batched rollout of ``episodes`` envs with uniform random actions."""
    envs = gym.make_vec(env_id, num_envs=episodes, embodiment=embodiment, **dict(env_kwargs or {}))
    envs.reset(seed=seed + EVAL_SEED_OFFSET)
    rng = np.random.default_rng(seed)
    low, high = envs.single_action_space.low, envs.single_action_space.high  # type: ignore[attr-defined]
    returns = np.zeros(episodes)
    steps = envs.unwrapped.max_episode_steps  # type: ignore[attr-defined]
    score = np.zeros(episodes)
    for _ in range(steps):
        a = rng.uniform(low, high, (episodes, len(low))).astype(np.float32)
        _, r, _, _, info = envs.step(a)
        returns += r
        score = info["eval_score"]
    envs.close()
    return {
        "eval_score_mean": float(np.mean(score)),
        "eval_success_rate": float(np.mean(score >= 1.0)),
        "eval_return_mean": float(np.mean(returns)),
        "episodes": episodes,
    }
