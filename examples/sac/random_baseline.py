"""The random-policy baseline: mean ``eval_score`` at the end of N episodes of uniform random
actions, on the same seeded layouts as ``train_sac.py``'s evaluation.

    python examples/sac/random_baseline.py --env-id VIRL-SweepToGoal-3debris --embodiment gripper \\
        --episodes 50 --seed 0 --out runs/random-gripper-3debris.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np

import virl  # noqa: F401  (registers the ids)

EVAL_SEED_OFFSET = 1_000_000  # config.yaml's eval.seed_offset


def random_eval_score(env_id: str, embodiment: str, episodes: int, seed: int) -> dict[str, float]:
    """One batched rollout of ``episodes`` envs with uniform random actions."""
    envs = gym.make_vec(env_id, num_envs=episodes, embodiment=embodiment)
    envs.reset(seed=seed + EVAL_SEED_OFFSET)
    rng = np.random.default_rng(seed)
    low, high = envs.single_action_space.low, envs.single_action_space.high
    returns = np.zeros(episodes)
    steps = envs.unwrapped.max_episode_steps  # type: ignore[attr-defined]
    score = np.zeros(episodes)
    for _ in range(steps):
        a = rng.uniform(low, high, (episodes, len(low))).astype(np.float32)
        _, r, _, _, info = envs.step(a)
        returns += r
        score = info["eval_score"]
    return {
        "eval_score_mean": float(np.mean(score)),
        "eval_success_rate": float(np.mean(score >= 1.0)),
        "eval_return_mean": float(np.mean(returns)),
        "episodes": episodes,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-id", default="VIRL-SweepToGoal-3debris")
    p.add_argument("--embodiment", default="gripper")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="write the result as JSON here (atomically)")
    args = p.parse_args()
    res = {"env_id": args.env_id, "embodiment": args.embodiment, "seed": args.seed, "policy": "random"}
    res.update(random_eval_score(args.env_id, args.embodiment, args.episodes, args.seed))
    text = json.dumps(res, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=args.out.parent, prefix=".tmp-")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, args.out)
    print(text)


if __name__ == "__main__":
    main()
