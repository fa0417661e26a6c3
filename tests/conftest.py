"""Shared helpers for the tests of the installed ``virl`` wheel."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import virl

ALL_IDS = sorted(virl.ENV_IDS)
OBSERVATIONS = ("state", "pixels", "both")
# Small frames keep pixel tests fast; the default (112) is exercised by the benchmark.
SMALL = 32


def rollout(env: gym.Env[Any, Any], seed: int, steps: int) -> list[Any]:
    """Observations and rewards of a seeded rollout with seeded random actions."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, _term, trunc, _info = env.step(env.action_space.sample())
        out += [obs, reward]
        if np.any(trunc):
            break
    return out


def flat(items: list[Any]) -> list[np.ndarray]:
    """Every array in a rollout, dicts flattened by key."""
    res: list[np.ndarray] = []
    for x in items:
        if isinstance(x, dict):
            res += [np.asarray(x[k]) for k in sorted(x)]
        else:
            res.append(np.asarray(x))
    return res


def same(a: list[Any], b: list[Any]) -> bool:
    fa, fb = flat(a), flat(b)
    return len(fa) == len(fb) and all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))


@pytest.fixture(params=ALL_IDS)
def env_id(request: pytest.FixtureRequest) -> str:
    return str(request.param)
