"""The random-policy baseline (``virl.rl.random_policy``): mean ``eval_score`` at the end of N
episodes of uniform random actions, on the same seeded layouts as SAC's evaluation.

    python examples/sac/random_baseline.py --env-id VIRL-SweepToGoal-3debris --embodiment gripper \\
        --episodes 50 --seed 0 --out runs/random-gripper-3debris.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from virl.atomic_write import write_text_atomic
from virl.rl.random_policy import random_eval_score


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
        write_text_atomic(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
