"""SAC's speed with a learned reward against the env's own reward: the same preset, seed and
step budget, one after the other in this process's machine state; one JSON line with both
runs' env steps/s, their ratio and where each run's time went (``time_split_s``).

    .venv/bin/python benchmarks/sac_reward_speed.py --embodiment gripper --steps 3000 \\
        --encoder builtin:gripper [--out /tmp/sac-speed]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from virl.rl import load_config, train


def run(reward: str, encoder: str | None, args: argparse.Namespace, out: Path) -> dict:
    overrides = [
        f"env.embodiment={args.embodiment}",
        f"env.reward={reward}",
        f"seed={args.seed}",
        f"collector.total_steps={args.steps}",
        f"collector.init_random_steps={min(args.steps // 3, 2000)}",
        f"eval.every={args.steps}",
        f"checkpoint.every={args.steps}",
        "logger.tensorboard=false",
        "logger.progress=false",
    ]
    if encoder:
        overrides.append(f"env.encoder={encoder}")
    cfg = load_config(args.preset, overrides)
    return train(cfg, out / reward, command="benchmarks/sac_reward_speed.py")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--embodiment", default="gripper")
    p.add_argument("--encoder", default="builtin:gripper", help="the learned reward's encoder")
    p.add_argument("--reward", default="virl", help="virl (a VIRL encoder) or learned (any method's folder)")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="run folders (default: a temporary folder)")
    args = p.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="sac-speed-"))
    t0 = time.time()
    env = run("env", None, args, out)
    learned = run(args.reward, args.encoder, args, out)
    keep = ("env_steps", "wall_s", "env_steps_per_s", "train_env_steps_per_s", "time_split_s")
    print(
        json.dumps(
            {
                "bench": "sac_reward_speed",
                "preset": args.preset,
                "embodiment": args.embodiment,
                "encoder": args.encoder,
                "steps": args.steps,
                "env_reward": {k: env[k] for k in keep},
                "learned_reward": {k: learned[k] for k in keep},
                "ratio_train_env_steps_per_s": round(
                    learned["train_env_steps_per_s"] / env["train_env_steps_per_s"], 3
                ),
                "machine": f"{platform.machine()} {os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}",
                "seconds": round(time.time() - t0, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
