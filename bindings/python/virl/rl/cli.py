"""``python -m virl.rl``: SAC on a Sweep-to-Goal env from the command line.

    python -m virl.rl --preset cpu --embodiment gripper --seed 0 --out runs/sac-gripper
    python -m virl.rl --preset cpu --out runs/sac-gripper --resume collector.total_steps=60000
    python -m virl.rl --reward learned --encoder runs/xirl-gripper --out runs/sac-xirl optim.tau=0.02

Trailing ``key=value`` arguments override any key of the config (``virl/rl/sac.yaml``, or
``--config FILE``); the flags are shortcuts for the common ones.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from virl.errors import VirlError
from virl.rl.config import DEFAULT_CONFIG, compose, load_config
from virl.rl.factories import REWARDS

__all__ = ["main", "parse_args"]

#: CLI flag -> config key (``None`` values mean "keep the preset's").
FLAGS = {
    "env_id": "env.id",
    "embodiment": "env.embodiment",
    "reward": "env.reward",
    "encoder": "env.encoder",
    "seed": "seed",
    "threads": "threads",
    "total_steps": "collector.total_steps",
    "init_random_steps": "collector.init_random_steps",
    "num_envs": "collector.num_envs",
    "eval_every": "eval.every",
    "eval_episodes": "eval.episodes",
    "checkpoint_every": "checkpoint.every",
    "batch_size": "optim.batch_size",
    "utd": "optim.utd_ratio",
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m virl.rl", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="any config key, e.g. optim.tau=0.01")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="the config file (base + presets)")
    p.add_argument("--preset", default="cpu", help="a preset of the config file: cpu (default) or paper")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--env-id")
    p.add_argument("--embodiment")
    p.add_argument("--reward", choices=REWARDS, help="env (default): the env's own dense reward")
    p.add_argument("--encoder", help="with --reward learned|virl: builtin:<embodiment> or an encoder folder")
    p.add_argument("--seed", type=int)
    p.add_argument("--threads", type=int, help="torch intra-op threads")
    p.add_argument("--total-steps", type=int)
    p.add_argument("--init-random-steps", type=int)
    p.add_argument("--num-envs", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--utd", type=float, help="gradient updates per env step")
    p.add_argument("--hidden", help="hidden sizes, comma separated, e.g. 256,256")
    p.add_argument("--lr", type=float, help="one learning rate for actor, critics and temperature")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The preset, then the flags, then the trailing overrides."""
    flags: dict[str, Any] = {}
    for flag, key in FLAGS.items():
        value = getattr(args, flag)
        if value is not None:
            flags[key] = value
    if args.hidden is not None:
        flags["network.hidden_sizes"] = [int(h) for h in args.hidden.split(",")]
    if args.lr is not None:
        for k in ("lr_actor", "lr_critic", "lr_alpha"):
            flags[f"optim.{k}"] = args.lr
    nested: dict[str, Any] = {}
    for key, value in flags.items():
        *parents, last = key.split(".")
        node = nested
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return compose(load_config(args.preset, (), args.config), nested, list(args.overrides))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    try:
        cfg = config_from_args(args)
        from virl.rl.loop import train

        results = train(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    except VirlError as e:
        raise SystemExit(f"error: {e}") from None
    print(json.dumps({k: v for k, v in results.items() if k != "curve"}))
    return results


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
