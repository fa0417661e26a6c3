"""Where a native vector env's step goes, with and without a learned reward: the env's own step
timers (``VecEnv.step_timings``) over random-action episodes, per batched step, and the
process's context switches. One JSON line.

    RAYON_NUM_THREADS=1 .venv/bin/python benchmarks/vec_env_step_timings.py --embodiment gripper \\
        --debris 3 --envs 4 --episodes 3 --encoder builtin:gripper
"""

from __future__ import annotations

import argparse
import json
import os
import resource

import gymnasium as gym
import numpy as np

import virl  # noqa: F401  (registers the env ids)


def measure(args: argparse.Namespace, reward: dict[str, str]) -> dict[str, float]:
    envs = gym.make_vec(
        f"VIRL-SweepToGoal-{args.debris}debris", num_envs=args.envs, embodiment=args.embodiment, **reward
    )
    native = envs.unwrapped.native
    rng = np.random.default_rng(0)

    def act() -> np.ndarray:
        return rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)

    envs.reset(seed=0)
    for _ in range(20):  # warm-up: renderer, model, caches
        envs.step(act())
    before, usage = dict(native.step_timings()), resource.getrusage(resource.RUSAGE_SELF)
    for ep in range(args.episodes):
        envs.reset(seed=1 + ep)
        for _ in range(native.spec.max_episode_steps):
            envs.step(act())
    after, usage_after = native.step_timings(), resource.getrusage(resource.RUSAGE_SELF)
    steps = after["steps"] - before["steps"]
    out = {f"{k[:-2]}_ms_per_step": 1000 * (after[k] - before[k]) / steps for k in after if k != "steps"}
    out["voluntary_switches_per_step"] = (usage_after.ru_nvcsw - usage.ru_nvcsw) / steps
    out["steps"] = steps
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--embodiment", default="gripper")
    p.add_argument("--debris", type=int, default=3)
    p.add_argument("--envs", type=int, default=4)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--encoder", default="builtin:gripper", help="the learned reward's encoder")
    args = p.parse_args()
    result = {
        "bench": "vec_env_step_timings",
        "embodiment": args.embodiment,
        "debris": args.debris,
        "envs": args.envs,
        "rayon_num_threads": os.environ.get("RAYON_NUM_THREADS"),
        "env_reward": measure(args, {}),
        "learned_reward": measure(args, {"reward": "virl", "encoder": args.encoder}),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
