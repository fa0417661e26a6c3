"""SAC on the VIRL Sweep-to-Goal environments with TorchRL.

The shape of TorchRL's ``sota-implementations/sac`` (``sac.py`` + ``utils.py`` + ``config.yaml``),
with the XIRL protocol: state observations stacked 3 frames, deterministic evaluation every
``eval.every`` env steps over ``eval.episodes`` episodes reporting the env's ``eval_score``.

    python examples/sac/train_sac.py --preset cpu --env-id VIRL-SweepToGoal-1debris \\
        --embodiment gripper --seed 0 --out runs/sac-gripper-1debris

Writes to ``--out``: ``config.yaml`` (resolved), ``metrics.csv`` (one row per evaluation),
``tensorboard/`` (if ``tensorboard`` is installed), ``checkpoint.pt`` (atomic; ``--resume``
continues from it), ``results.json`` and ``eval_score.png`` (if ``matplotlib`` is installed).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from tensordict import TensorDictBase  # noqa: E402
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type  # noqa: E402
from torchrl.modules import ProbabilisticActor  # noqa: E402
from utils import (  # noqa: E402
    Config,
    MetricsLogger,
    Progress,
    make_collector,
    make_environment,
    make_loss_module,
    make_multi_step,
    make_optimizer,
    make_replay_buffer,
    make_sac_agent,
    max_episode_steps,
    save_plot,
)

CHECKPOINT = "checkpoint.pt"

# ====================================================================
# Config
# ------


def deep_update(base: dict[str, Any], upd: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in upd.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_update(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def set_key(cfg: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    node = cfg
    for p in parents:
        if not isinstance(node.get(p), dict):
            raise KeyError(f"unknown config key {dotted!r}")
        node = node[p]
    if last not in node:
        raise KeyError(f"unknown config key {dotted!r}")
    node[last] = value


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


def load_config(path: Path, preset: str, args: argparse.Namespace) -> Config:
    """``base`` from ``config.yaml``, then the preset, then ``--set key=value``, then flags."""
    raw = yaml.safe_load(path.read_text())
    if preset not in raw["presets"]:
        raise SystemExit(f"unknown preset {preset!r}; config.yaml has {sorted(raw['presets'])}")
    cfg = deep_update(raw["base"], raw["presets"][preset])
    cfg["preset"] = preset
    for item in args.set or []:
        key, _, value = item.partition("=")
        set_key(cfg, key, yaml.safe_load(value))
    for flag, key in FLAGS.items():
        value = getattr(args, flag)
        if value is not None:
            set_key(cfg, key, value)
    if args.hidden is not None:
        set_key(cfg, "network.hidden_sizes", [int(h) for h in args.hidden.split(",")])
    if args.lr is not None:
        for k in ("lr_actor", "lr_critic", "lr_alpha"):
            set_key(cfg, f"optim.{k}", args.lr)
    return cfg


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, default=HERE / "config.yaml")
    p.add_argument("--preset", default="cpu", help="a preset of config.yaml: paper or cpu")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--env-id")
    p.add_argument("--embodiment")
    p.add_argument("--reward", choices=["env", "virl"], help="env: the env's own reward (default)")
    p.add_argument("--encoder", help="with --reward virl: builtin:<embodiment> or a checkpoint path")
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
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="any config key, e.g. optim.tau=0.01")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


# ====================================================================
# Seeds, checkpoints, evaluation
# ------------------------------


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """``torch.save`` to a temporary file in the same folder, then ``os.replace`` (atomic)."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def evaluate(eval_env: EnvBase, actor: ProbabilisticActor, seed: int, steps: int) -> dict[str, float]:
    """One batched rollout of ``eval.episodes`` episodes with the policy mean, on the same
    seeded layouts at every evaluation; the score is ``eval_score`` at the episode's end."""
    eval_env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = eval_env.rollout(steps, actor, break_when_any_done=False)
    score = td["next", "eval_score"][:, -1]
    return {
        "eval_score_mean": score.mean().item(),
        "eval_success_rate": (score >= 1.0).float().mean().item(),
        "eval_return_mean": td["next", "reward"].sum(dim=(-2, -1)).mean().item(),
    }


def episode_returns(td: TensorDictBase) -> list[float]:
    done = td["next", "done"].squeeze(-1)
    return td["next", "episode_reward"].squeeze(-1)[done].tolist()


# ====================================================================
# Main
# ----


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    cfg = load_config(args.config, args.preset, args)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    ckpt: dict[str, Any] | None = None
    if ckpt_path.exists():
        if not args.resume:
            raise SystemExit(f"{ckpt_path} exists: pass --resume to continue it or choose another --out")
        ckpt = torch.load(ckpt_path, weights_only=False)
        assert ckpt is not None
        old = dict(ckpt["config"], collector=dict(ckpt["config"]["collector"], total_steps=None))
        new = dict(cfg, collector=dict(cfg["collector"], total_steps=None))
        if old != new:
            print("warning: the config differs from the checkpoint's; using the new one", file=sys.stderr)
    elif args.resume:
        print(f"no {ckpt_path}: starting a new run", file=sys.stderr)
    (out / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))

    torch.set_num_threads(int(cfg["threads"]))
    seed = int(cfg["seed"])
    seed_everything(seed)

    train_env, eval_env = make_environment(cfg)
    episode_len = max_episode_steps(eval_env)
    model, actor = make_sac_agent(cfg, train_env)
    loss_module, target_updater = make_loss_module(cfg, model)
    optimizers = make_optimizer(cfg, loss_module)
    replay_buffer = make_replay_buffer(cfg)
    multi_step = make_multi_step(cfg)

    total_steps = int(cfg["collector"]["total_steps"])
    init_random = int(cfg["collector"]["init_random_steps"])
    eval_every = int(cfg["eval"]["every"])
    ckpt_every = int(cfg["checkpoint"]["every"])
    eval_seed = seed + int(cfg["eval"]["seed_offset"])
    utd = float(cfg["optim"]["utd_ratio"])
    target_period = int(cfg["optim"]["target_update_period"])
    policy_delay = int(cfg["optim"].get("policy_delay", 1))

    st: dict[str, Any] = {
        "env_steps": 0,
        "updates": 0,
        "wall_s": 0.0,
        "eval_wall_s": 0.0,
        "update_credit": 0.0,
    }
    if ckpt is not None:
        loss_module.load_state_dict(ckpt["loss_module"])
        for name, opt in optimizers.items():
            opt.load_state_dict(ckpt["optimizers"][name])
        if "replay_buffer" in ckpt:
            replay_buffer.load_state_dict(ckpt["replay_buffer"])
        st.update(ckpt["state"])
        set_rng_state(ckpt["rng"])
        print(f"resumed at {st['env_steps']} env steps", file=sys.stderr)
    # A resumed run starts fresh episodes (the simulator's streams are not checkpointed), seeded
    # from the step count so that they differ from the episodes already played.
    train_env.set_seed(seed + st["env_steps"])

    logger = MetricsLogger(out, bool(cfg["logger"]["tensorboard"]), st["env_steps"] if ckpt else None)
    collector = make_collector(
        cfg,
        train_env,
        actor,
        total_frames=max(total_steps - st["env_steps"], 1),
        init_random_frames=max(init_random - st["env_steps"], 0),
    )
    progress = Progress(total_steps, st["env_steps"], not args.no_progress and cfg["logger"]["progress"])
    losses: list[torch.Tensor] = []
    train_returns: list[float] = []
    last: dict[str, float] = {}
    t0 = time.monotonic() - st["wall_s"]

    def record_eval() -> None:
        te = time.monotonic()
        metrics = evaluate(eval_env, actor, eval_seed, episode_len)
        st["eval_wall_s"] += time.monotonic() - te
        row: dict[str, Any] = {
            "env_steps": st["env_steps"],
            "updates": st["updates"],
            "wall_s": round(time.monotonic() - t0, 2),
            **{k: round(v, 5) for k, v in metrics.items()},
        }
        if train_returns:
            row["train_return_mean"] = round(float(np.mean(train_returns)), 4)
            train_returns.clear()
        if losses:
            mean = torch.stack(losses).mean(0).tolist()
            keys = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")
            row.update({k: round(v, 5) for k, v in zip(keys, mean, strict=True)})
            losses.clear()
        logger.log(row)
        last.update(metrics)

    def checkpoint() -> None:
        st["wall_s"] = time.monotonic() - t0
        payload: dict[str, Any] = {
            "config": cfg,
            "state": dict(st),
            "loss_module": loss_module.state_dict(),  # actor, critics, target critics, log_alpha
            "optimizers": {k: o.state_dict() for k, o in optimizers.items()},
            "rng": rng_state(),
        }
        if cfg["checkpoint"]["replay_buffer"]:
            payload["replay_buffer"] = replay_buffer.state_dict()
        save_checkpoint(ckpt_path, payload)

    for data in collector:
        n = data.numel()
        train_returns += episode_returns(data)
        if multi_step is not None:
            data = multi_step.inv(data)  # [num_envs, time]; None until n steps are held
        if data is not None:
            replay_buffer.extend(data.reshape(-1))
        prev = st["env_steps"]
        st["env_steps"] += n

        if st["env_steps"] >= init_random:
            st["update_credit"] += utd * n
            while st["update_credit"] >= 1.0:
                st["update_credit"] -= 1.0
                loss_td = loss_module(replay_buffer.sample())
                # The actor and the temperature step every `policy_delay` critic updates.
                update_actor = st["updates"] % policy_delay == 0
                loss = loss_td["loss_qvalue"]
                if update_actor:
                    loss = loss + loss_td["loss_actor"] + loss_td["loss_alpha"]
                for opt in optimizers.values():
                    opt.zero_grad(set_to_none=True)
                loss.backward()
                for name, opt in optimizers.items():
                    if update_actor or name == "critic":
                        opt.step()
                st["updates"] += 1
                if target_updater is not None and st["updates"] % target_period == 0:
                    target_updater.step()
                losses.append(
                    torch.stack(
                        [loss_td[k].detach() for k in ("loss_actor", "loss_qvalue", "loss_alpha")]
                        + [loss_td["alpha"].detach(), loss_td["entropy"].detach()]
                    )
                )

        if st["env_steps"] // eval_every > prev // eval_every or st["env_steps"] >= total_steps:
            record_eval()
        if st["env_steps"] // ckpt_every > prev // ckpt_every or st["env_steps"] >= total_steps:
            checkpoint()
        progress.update(n, {"score": f"{last.get('eval_score_mean', float('nan')):.2f}"})
        if st["env_steps"] >= total_steps:
            break

    progress.close()
    collector.shutdown()
    logger.close()
    wall_s = time.monotonic() - t0
    rows = logger.rows
    scores = [float(r["eval_score_mean"]) for r in rows]
    best = int(np.argmax(scores)) if scores else -1
    threshold = float(cfg["eval"]["threshold"])
    reached = [int(r["env_steps"]) for r in rows if float(r["eval_score_mean"]) >= threshold]
    results = {
        "env_id": cfg["env"]["id"],
        "embodiment": cfg["env"]["embodiment"],
        "reward": cfg["env"]["reward"],
        "preset": cfg["preset"],
        "seed": seed,
        "env_steps": st["env_steps"],
        "updates": st["updates"],
        "final_eval_score": scores[-1] if scores else None,
        "best_eval_score": scores[best] if scores else None,
        "best_at_env_steps": int(rows[best]["env_steps"]) if scores else None,
        f"first_env_steps_at_{threshold}": reached[0] if reached else None,
        "wall_s": round(wall_s, 2),
        "eval_wall_s": round(st["eval_wall_s"], 2),
        "env_steps_per_s": round(st["env_steps"] / max(wall_s, 1e-9), 1),
        "train_env_steps_per_s": round(st["env_steps"] / max(wall_s - st["eval_wall_s"], 1e-9), 1),
        "curve": [[int(r["env_steps"]), float(r["eval_score_mean"])] for r in rows],
        "command": " ".join([sys.executable, *sys.argv]),
    }
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    os.replace(tmp, out / "results.json")
    title = f"SAC {cfg['env']['id']} {cfg['env']['embodiment']} ({cfg['preset']}, seed {seed})"
    if not save_plot(rows, out / "eval_score.png", title):
        print("matplotlib is not installed: no eval_score.png", file=sys.stderr)
    print(json.dumps({k: v for k, v in results.items() if k != "curve"}))
    return results


if __name__ == "__main__":
    main()
