"""The registered environment ids: one table, kept apart from the env classes.

Episode length is not registered: it comes from the native spec (and depends on the embodiment),
and the environment truncates itself. ``bindings/README-python.md`` lists this same table.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

ENTRY_POINT = "virl.sweep_to_goal_env:SweepToGoalEnv"
VECTOR_ENTRY_POINT = "virl.sweep_to_goal_vec_env:SweepToGoalVecEnv"

#: id -> the kwargs it fixes (any other kwarg may be passed to ``gym.make``/``gym.make_vec``).
ENV_IDS: dict[str, dict[str, Any]] = {
    # Sweep k debris; Task I (extrapolation) is k = 3 with any embodiment.
    **{f"VIRL-SweepToGoal-{k}debris": {"num_debris": k} for k in range(1, 7)},
    # Task II: sweep the 2 debris sharing the target shape, leave the third out.
    "VIRL-SweepToGoal-SameShape-v0": {
        "num_debris": 3,
        "variant": "same_shape",
        "same_shape_k": 2,
    },
    # Task III: 3 debris with shapes and goal colour drawn per episode.
    "VIRL-SweepToGoal-DomainShift-v0": {"num_debris": 3, "variant": "domain_shift"},
}


def register_envs() -> None:
    """Registers every id in :data:`ENV_IDS` (idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=ENTRY_POINT,
            vector_entry_point=VECTOR_ENTRY_POINT,
            kwargs=dict(kwargs),
        )
