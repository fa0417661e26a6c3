"""``env.sort_debris``: the learner's state with its debris slots ordered by distance to the goal.

Checked against the state layout itself: after sorting, each slot's distances must still be the
ones its own x, y give (so a debris' values moved together), the goal distances must not
increase from slot to slot, and nothing but the debris slots may change.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import virl  # noqa: F401

DIST_NORM = 2.828


def raw_states(embodiment: str, num_debris: int, steps: int = 30, **kwargs: object) -> np.ndarray:
    """States of a few random-action episodes, ``[steps * envs, D]``."""
    env = gym.make_vec(f"VIRL-SweepToGoal-{num_debris}debris", num_envs=4, embodiment=embodiment, **kwargs)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32))
        out.append(obs)
    env.close()
    return np.concatenate(out).astype(np.float32)


def check_sorted(raw: np.ndarray, sorted_: np.ndarray, n: int, flags: bool) -> None:
    d = raw.shape[1]
    xs, ys = sorted_[:, 2 : 2 + 2 * n : 2], sorted_[:, 3 : 3 + 2 * n : 2]
    robot_dist = sorted_[:, 4 + 2 * n : 4 + 3 * n]
    goal_dist = sorted_[:, 4 + 3 * n : 4 + 4 * n]
    rx, ry = sorted_[:, :1], sorted_[:, 1:2]
    # Each slot's distances are those of its own position: the four values moved together.
    np.testing.assert_allclose(goal_dist, np.abs(ys - 1.0) / DIST_NORM, atol=1e-5)
    np.testing.assert_allclose(robot_dist, np.hypot(rx - xs, ry - ys) / DIST_NORM, atol=1e-5)
    assert (np.diff(goal_dist, axis=1) <= 0).all(), "slots not ordered farthest first"
    # The same debris, in another order.
    raw_xy = np.stack([raw[:, 2 : 2 + 2 * n : 2], raw[:, 3 : 3 + 2 * n : 2]], -1)
    new_xy = np.stack([xs, ys], -1)
    for r, s in zip(raw_xy, new_xy, strict=True):
        assert sorted(map(tuple, r)) == sorted(map(tuple, s))
    # Robot pose, heading and the values after the debris stay where they were.
    keep = [0, 1, 2 + 2 * n, 3 + 2 * n, *range(4 + 4 * n, d - (n if flags else 0))]
    np.testing.assert_array_equal(sorted_[:, keep], raw[:, keep])
    if flags:  # a target flag follows its debris
        for r, s in zip(raw, sorted_, strict=True):
            owner = {(r[2 + 2 * i], r[3 + 2 * i]): r[d - n + i] for i in range(n)}
            for i in range(n):
                assert s[d - n + i] == owner[(s[2 + 2 * i], s[3 + 2 * i])]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize(
    ("embodiment", "num_debris", "kwargs"),
    [
        ("gripper", 3, {}),  # the finger opening follows the debris values
        ("medium_stick", 4, {}),
        ("short_stick", 4, {"variant": "same_shape", "same_shape_k": 2}),  # target flags last
        ("gripper", 3, {"variant": "same_shape", "same_shape_k": 1}),  # fingers and flags
    ],
)
def test_sorted_slots_keep_each_debris_values_together(
    embodiment: str, num_debris: int, kwargs: dict[str, object]
) -> None:
    import torch

    from virl.rl.sort_debris import debris_columns, sort_debris

    raw = raw_states(embodiment, num_debris, **kwargs)
    cols = debris_columns(num_debris, raw.shape[1])
    flags = "variant" in kwargs
    assert cols.shape == (num_debris, 5 if flags else 4)
    out = sort_debris(torch.from_numpy(raw), cols).numpy()
    check_sorted(raw, out, num_debris, flags)
    moved = (out != raw).any(axis=1).mean()
    assert moved > 0.1, f"only {moved:.0%} of the states were reordered: the check proves little"


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_state_that_does_not_fit_the_debris_count_is_refused() -> None:
    from virl.rl.sort_debris import debris_columns

    with pytest.raises(ValueError, match="17 values does not fit 2 debris"):
        debris_columns(2, 17)
    assert debris_columns(1, 9).tolist() == [[2, 3, 6, 7]]  # one debris: fingers or flag, no sort


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_the_learner_env_sees_each_stacked_state_sorted() -> None:
    import torch

    from virl.rl.config import load_config
    from virl.rl.factories import make_environment
    from virl.rl.sort_debris import debris_columns, sort_debris

    # 6 debris start in a grid (up to 5 start in a row), so the order changes at once.
    over = ["env.id=VIRL-SweepToGoal-6debris", "env.embodiment=short_stick", "eval.episodes=3"]
    envs = {s: make_environment(load_config("cpu", [*over, f"env.sort_debris={s}"]))[1] for s in (0, 1)}
    rollouts = {}
    for s, env in envs.items():
        env.set_seed(7)
        torch.manual_seed(0)
        rollouts[s] = env.rollout(12)  # random actions from the same torch stream
    plain, ordered = rollouts[0]["next", "observation"], rollouts[1]["next", "observation"]
    d = plain.shape[-1] // 3  # 3 stacked states
    cols = debris_columns(6, d)
    for k in range(3):
        block = slice(k * d, (k + 1) * d)
        torch.testing.assert_close(ordered[..., block], sort_debris(plain[..., block], cols))
    assert not torch.equal(ordered, plain)
